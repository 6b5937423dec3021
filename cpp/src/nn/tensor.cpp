#include "keypose/nn/tensor.hpp"

#include <algorithm>
#include <limits>

namespace keypose::nn {

std::string shape_string(const Shape& shape) {
  std::string s = "(";
  for (std::size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  if (shape.size() == 1) s += ",";
  return s + ")";
}

std::int64_t shape_numel(const Shape& shape) {
  std::int64_t n = 1;
  for (std::int64_t d : shape) {
    if (d < 0) throw std::invalid_argument("tensor shape " + shape_string(shape) + " has a negative extent");
    if (d != 0 && n > std::numeric_limits<std::int64_t>::max() / d) {
      throw std::invalid_argument("tensor shape " + shape_string(shape) + " is too large");
    }
    n *= d;
  }
  return n;
}

Tensor::Tensor(Shape shape) : shape_(std::move(shape)) {
  data_.assign(static_cast<std::size_t>(shape_numel(shape_)), 0.0f);
}

Tensor::Tensor(Shape shape, const float* data) : shape_(std::move(shape)) {
  const auto n = static_cast<std::size_t>(shape_numel(shape_));
  data_.assign(data, data + n);
}

std::int64_t Tensor::dim(int i) const {
  const int r = rank();
  const int k = i < 0 ? i + r : i;
  if (k < 0 || k >= r) {
    throw std::out_of_range("tensor of shape " + shape_string(shape_) + " has no dimension " +
                            std::to_string(i));
  }
  return shape_[static_cast<std::size_t>(k)];
}

void Tensor::resize(const Shape& shape) {
  const auto n = static_cast<std::size_t>(shape_numel(shape));
  shape_ = shape;
  data_.resize(n);
}

void Tensor::reshape(const Shape& shape) {
  if (shape_numel(shape) != numel()) {
    throw std::invalid_argument("cannot reshape a tensor of shape " + shape_string(shape_) + " to " +
                                shape_string(shape));
  }
  shape_ = shape;
}

void Tensor::fill(float value) {
  std::fill(data_.begin(), data_.end(), value);
}

void Tensor::require_shape(const Shape& expected, const std::string& what) const {
  if (shape_ != expected) {
    throw std::invalid_argument(what + ": expected shape " + shape_string(expected) + ", got " +
                                shape_string(shape_));
  }
}

}  // namespace keypose::nn
