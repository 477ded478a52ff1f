#include "model/normal_rng.h"

#include <cmath>
#include <numbers>

namespace mdf {

float NormalRng::Next() {
  if (has_spare_) {
    has_spare_ = false;
    return static_cast<float>(spare_);
  }
  // 53-bit uniforms; u1 in (0, 1] so log(u1) is finite.
  constexpr double kScale = 1.0 / 9007199254740992.0;  // 2^-53
  const double u1 = (static_cast<double>(engine_() >> 11) + 1.0) * kScale;
  const double u2 = static_cast<double>(engine_() >> 11) * kScale;
  const double r = std::sqrt(-2.0 * std::log(u1));
  const double theta = 2.0 * std::numbers::pi * u2;
  spare_ = r * std::sin(theta);
  has_spare_ = true;
  return static_cast<float>(r * std::cos(theta));
}

void NormalRng::Fill(std::span<float> out) {
  for (float& v : out) v = Next();
}

}  // namespace mdf
