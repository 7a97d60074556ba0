#pragma once
// Index types shared by the whole library. Node indices fit 32 bits (10^6 agents and far
// beyond); link offsets are 64-bit so that link counts are never the limit.
#include <cstdint>

namespace perron {
using NodeIndex = std::int32_t;
using LinkIndex = std::int64_t;
}  // namespace perron
