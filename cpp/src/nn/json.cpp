// The weight-file header's JSON: nlohmann-json parses (RFC 8259, escapes, numbers, byte
// offsets in its errors) and its SAX events build the project's path-aware value, which also
// refuses duplicate members and nesting deeper than 64 levels.
#include "keypose/nn/json.hpp"

#include <nlohmann/json.hpp>

#include <cmath>
#include <stdexcept>

namespace keypose::nn {

class JsonParser {
 public:
  using json = nlohmann::json;

  explicit JsonParser(const std::string& what) : what_(what) { root_.path_ = what; }

  Json parse(std::string_view text) {
    if (!json::sax_parse(text.begin(), text.end(), this, json::input_format_t::json, true)) {
      throw std::runtime_error(what_ + ": invalid JSON" + (error_.empty() ? std::string() : ": " + error_));
    }
    return std::move(root_);
  }

  // The SAX interface of nlohmann::json::sax_parse.
  bool null() { return scalar(Json::Type::Null) != nullptr; }
  bool boolean(bool b) {
    Json* v = scalar(Json::Type::Bool);
    return v != nullptr && (v->bool_ = b, true);
  }
  bool number_integer(json::number_integer_t n) { return number(static_cast<double>(n)); }
  bool number_unsigned(json::number_unsigned_t n) { return number(static_cast<double>(n)); }
  bool number_float(json::number_float_t x, const json::string_t&) { return number(x); }
  bool string(json::string_t& s) {
    Json* v = scalar(Json::Type::String);
    return v != nullptr && (v->string_ = std::move(s), true);
  }
  bool binary(json::binary_t&) { return refuse("binary values are not JSON"); }
  bool start_object(std::size_t) { return open(Json::Type::Object); }
  bool key(json::string_t& k) {
    Json& object = *open_.back();
    for (const auto& member : object.object_) {
      if (member.first == k) return refuse(object.path_ + ": duplicate member '" + k + "'");
    }
    key_ = std::move(k);
    return true;
  }
  bool end_object() { return close(); }
  bool start_array(std::size_t) { return open(Json::Type::Array); }
  bool end_array() { return close(); }
  bool parse_error(std::size_t byte, const std::string&, const nlohmann::detail::exception& error) {
    if (error_.empty()) error_ = "at byte " + std::to_string(byte) + ": " + error.what();
    return false;
  }

 private:
  static constexpr std::size_t kMaxDepth = 64;

  bool refuse(std::string message) {
    error_ = std::move(message);
    return false;
  }

  //! The next value's slot: the root, a new array element or the member named by key_.
  Json* slot(Json::Type type) {
    Json* v;
    if (open_.empty()) {
      if (root_done_) return nullptr;
      root_done_ = true;
      v = &root_;
    } else if (open_.back()->type_ == Json::Type::Array) {
      Json& array = *open_.back();
      array.array_.emplace_back();
      v = &array.array_.back();
      v->path_ = array.path_ + "[" + std::to_string(array.array_.size() - 1) + "]";
    } else {
      Json& object = *open_.back();
      object.object_.emplace_back(key_, Json());
      v = &object.object_.back().second;
      v->path_ = object.path_ + "." + key_;
    }
    v->type_ = type;
    return v;
  }
  Json* scalar(Json::Type type) { return slot(type); }
  bool number(double x) {
    Json* v = scalar(Json::Type::Number);
    return v != nullptr && (v->number_ = x, true);
  }
  bool open(Json::Type type) {
    if (open_.size() >= kMaxDepth) return refuse("nesting deeper than 64 levels");
    Json* v = slot(type);
    if (v == nullptr) return false;
    open_.push_back(v);  // its parent's container does not grow until it is closed
    return true;
  }
  bool close() {
    open_.pop_back();
    return true;
  }

  std::string what_;
  Json root_;
  bool root_done_ = false;
  std::vector<Json*> open_;
  std::string key_;
  std::string error_;
};

Json Json::parse(std::string_view text, const std::string& what) {
  return JsonParser(what).parse(text);
}

namespace {
const char* type_name(Json::Type t) {
  switch (t) {
    case Json::Type::Null:
      return "null";
    case Json::Type::Bool:
      return "a boolean";
    case Json::Type::Number:
      return "a number";
    case Json::Type::String:
      return "a string";
    case Json::Type::Array:
      return "an array";
    case Json::Type::Object:
      return "an object";
  }
  return "?";
}
}  // namespace

void Json::type_error(const char* expected) const {
  throw std::runtime_error(path_ + ": expected " + expected + ", got " + type_name(type_));
}

const Json& Json::at(const std::string& key) const {
  if (type_ != Type::Object) type_error("an object");
  for (const auto& member : object_) {
    if (member.first == key) return member.second;
  }
  throw std::runtime_error(path_ + ": missing '" + key + "'");
}

const Json& Json::at(std::size_t i) const {
  if (type_ != Type::Array) type_error("an array");
  if (i >= array_.size()) {
    throw std::runtime_error(path_ + ": index " + std::to_string(i) + " out of range (size " +
                             std::to_string(array_.size()) + ")");
  }
  return array_[i];
}

bool Json::contains(const std::string& key) const {
  if (type_ != Type::Object) return false;
  for (const auto& member : object_) {
    if (member.first == key) return true;
  }
  return false;
}

std::size_t Json::size() const {
  if (type_ == Type::Array) return array_.size();
  if (type_ == Type::Object) return object_.size();
  return 0;
}

double Json::as_number() const {
  if (type_ != Type::Number) type_error("a number");
  return number_;
}

std::int64_t Json::as_int() const {
  const double v = as_number();
  if (!(std::floor(v) == v) || std::fabs(v) > 9.007199254740992e15) {
    throw std::runtime_error(path_ + ": expected an integer, got " + std::to_string(v));
  }
  return static_cast<std::int64_t>(v);
}

bool Json::as_bool() const {
  if (type_ != Type::Bool) type_error("a boolean");
  return bool_;
}

const std::string& Json::as_string() const {
  if (type_ != Type::String) type_error("a string");
  return string_;
}

const std::vector<Json>& Json::as_array() const {
  if (type_ != Type::Array) type_error("an array");
  return array_;
}

const std::vector<std::pair<std::string, Json>>& Json::as_object() const {
  if (type_ != Type::Object) type_error("an object");
  return object_;
}

double Json::number_or(const std::string& key, double fallback) const {
  return contains(key) ? at(key).as_number() : fallback;
}

std::int64_t Json::int_or(const std::string& key, std::int64_t fallback) const {
  return contains(key) ? at(key).as_int() : fallback;
}

std::string Json::string_or(const std::string& key, const std::string& fallback) const {
  return contains(key) ? at(key).as_string() : fallback;
}

std::vector<double> Json::as_numbers() const {
  std::vector<double> out;
  for (const Json& v : as_array()) out.push_back(v.as_number());
  return out;
}

std::vector<std::int64_t> Json::as_ints() const {
  std::vector<std::int64_t> out;
  for (const Json& v : as_array()) out.push_back(v.as_int());
  return out;
}

}  // namespace keypose::nn
