#pragma once
//! A small dense float32 tensor: row-major, up to rank 4, 64-byte aligned storage. The type
//! the inference engine passes between layers; attention will use rank-3/4 views of it
//! (batch, sequence, heads, features). No Eigen in the public headers, so translation units
//! compiled with other SIMD flags can share these types safely.

#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <new>
#include <stdexcept>
#include <string>
#include <vector>

namespace keypose::nn {

//! Allocator handing out 64-byte aligned blocks (one cache line, one AVX-512 register).
template <typename T>
struct AlignedAllocator {
  using value_type = T;
  static constexpr std::size_t kAlignment = 64;
  AlignedAllocator() noexcept = default;
  template <typename U>
  AlignedAllocator(const AlignedAllocator<U>&) noexcept {}
  T* allocate(std::size_t n) {
    if (n == 0) return nullptr;
    void* p = ::operator new(n * sizeof(T), std::align_val_t(kAlignment));
    return static_cast<T*>(p);
  }
  void deallocate(T* p, std::size_t) noexcept {
    if (p) ::operator delete(p, std::align_val_t(kAlignment));
  }
  template <typename U>
  bool operator==(const AlignedAllocator<U>&) const noexcept {
    return true;
  }
  template <typename U>
  bool operator!=(const AlignedAllocator<U>&) const noexcept {
    return false;
  }
};

using AlignedFloats = std::vector<float, AlignedAllocator<float>>;
using Shape = std::vector<std::int64_t>;

//! "(2, 3)" style text of a shape, for error messages.
std::string shape_string(const Shape& shape);
//! Number of elements of a shape (1 for rank 0); throws on a negative extent.
std::int64_t shape_numel(const Shape& shape);

class Tensor {
 public:
  Tensor() = default;
  //! A zero-filled tensor of the given shape.
  explicit Tensor(Shape shape);
  Tensor(std::initializer_list<std::int64_t> shape) : Tensor(Shape(shape)) {}
  //! A tensor holding a copy of `data` (shape_numel(shape) floats).
  Tensor(Shape shape, const float* data);

  const Shape& shape() const { return shape_; }
  int rank() const { return static_cast<int>(shape_.size()); }
  //! Extent of dimension i; negative i counts from the end.
  std::int64_t dim(int i) const;
  std::int64_t numel() const { return static_cast<std::int64_t>(data_.size()); }
  bool empty() const { return data_.empty(); }

  float* data() { return data_.data(); }
  const float* data() const { return data_.data(); }
  float* row(std::int64_t i) { return data_.data() + i * row_stride(); }
  const float* row(std::int64_t i) const { return data_.data() + i * row_stride(); }
  //! Elements of one index of the first dimension.
  std::int64_t row_stride() const { return shape_.empty() || shape_[0] == 0 ? 0 : numel() / shape_[0]; }

  float& operator[](std::int64_t i) { return data_[static_cast<std::size_t>(i)]; }
  float operator[](std::int64_t i) const { return data_[static_cast<std::size_t>(i)]; }
  float& at(std::int64_t i, std::int64_t j) { return data_[static_cast<std::size_t>(i * shape_[1] + j)]; }
  float at(std::int64_t i, std::int64_t j) const {
    return data_[static_cast<std::size_t>(i * shape_[1] + j)];
  }

  //! Changes the shape, keeping the allocation when it is large enough; contents unspecified.
  void resize(const Shape& shape);
  //! The same data under another shape with the same number of elements.
  void reshape(const Shape& shape);
  void fill(float value);

  //! Throws std::invalid_argument naming `what` unless the shape is exactly `expected`.
  void require_shape(const Shape& expected, const std::string& what) const;

 private:
  Shape shape_;
  AlignedFloats data_;
};

}  // namespace keypose::nn
