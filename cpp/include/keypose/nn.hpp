#pragma once
//! The inference engine for the trained networks (docs/predictor.md): tensors, the weight
//! file reader, kernels with their references, layers, the keypose predictor, the diffusion
//! policies and their samplers.

#include "keypose/nn/json.hpp"
#include "keypose/nn/kernels.hpp"
#include "keypose/nn/layers.hpp"
#include "keypose/nn/policy.hpp"
#include "keypose/nn/predictor.hpp"
#include "keypose/nn/scheduler.hpp"
#include "keypose/nn/tensor.hpp"
#include "keypose/nn/weights.hpp"
