#pragma once
//! A JSON value for the header of the weight file, parsed by nlohmann-json (RFC 8259). Parse
//! errors name the byte offset; duplicate members and nesting deeper than 64 levels are
//! refused; the typed accessors name the key path, e.g. "header.architecture.hidden_dim:
//! expected an integer, got a string". Numbers are held as doubles (integers exact to 2^53).

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

namespace keypose::nn {

class Json {
 public:
  enum class Type { Null, Bool, Number, String, Array, Object };

  Json() = default;  // null
  static Json parse(std::string_view text, const std::string& what = "json");

  Type type() const { return type_; }
  bool is_null() const { return type_ == Type::Null; }
  bool is_object() const { return type_ == Type::Object; }
  bool is_array() const { return type_ == Type::Array; }
  bool is_number() const { return type_ == Type::Number; }
  bool is_string() const { return type_ == Type::String; }

  //! Member `key` of an object; throws naming the path when absent or when this is no object.
  const Json& at(const std::string& key) const;
  //! Element i of an array.
  const Json& at(std::size_t i) const;
  bool contains(const std::string& key) const;
  std::size_t size() const;  // elements of an array or members of an object

  double as_number() const;
  //! The number as an integer; throws unless it is integral and fits in int64.
  std::int64_t as_int() const;
  bool as_bool() const;
  const std::string& as_string() const;
  const std::vector<Json>& as_array() const;
  //! Members in file order.
  const std::vector<std::pair<std::string, Json>>& as_object() const;

  //! Convenience: `at(key)` read as a number/int/string, or `fallback` when the key is absent.
  double number_or(const std::string& key, double fallback) const;
  std::int64_t int_or(const std::string& key, std::int64_t fallback) const;
  std::string string_or(const std::string& key, const std::string& fallback) const;
  //! An array of numbers as doubles.
  std::vector<double> as_numbers() const;
  std::vector<std::int64_t> as_ints() const;

  //! Path of this value inside the document, e.g. "header.tensors[3].shape".
  const std::string& path() const { return path_; }

 private:
  friend class JsonParser;
  [[noreturn]] void type_error(const char* expected) const;

  Type type_ = Type::Null;
  bool bool_ = false;
  double number_ = 0.0;
  std::string string_;
  std::vector<Json> array_;
  std::vector<std::pair<std::string, Json>> object_;
  std::string path_;
};

}  // namespace keypose::nn
