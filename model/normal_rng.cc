#include "model/normal_rng.h"

#include <cassert>
#include <cmath>
#include <numbers>

namespace mdf {
namespace {

// Box-Muller's radius and angle of a pair of uniforms. One function for the
// pair computed at once and for a sin half computed later, so both give the
// same bits.
struct Polar {
  double r, theta;
};
Polar ToPolar(double u1, double u2) {
  return {std::sqrt(-2.0 * std::log(u1)), 2.0 * std::numbers::pi * u2};
}

}  // namespace

float NormalRng::Next() { return Draw(/*needed=*/true); }

float NormalRng::Draw(bool needed) {
  if (has_spare_) {
    has_spare_ = false;
    if (!needed) return 0.0f;
    if (!spare_ready_) {  // The cos half was skipped.
      const Polar p = ToPolar(spare_u1_, spare_u2_);
      spare_ = p.r * std::sin(p.theta);
    }
    return static_cast<float>(spare_);
  }
  // 53-bit uniforms; u1 in (0, 1] so log(u1) is finite.
  constexpr double kScale = 1.0 / 9007199254740992.0;  // 2^-53
  const double u1 = (static_cast<double>(engine_() >> 11) + 1.0) * kScale;
  const double u2 = static_cast<double>(engine_() >> 11) * kScale;
  has_spare_ = true;
  if (!needed) {
    spare_ready_ = false;
    spare_u1_ = u1;
    spare_u2_ = u2;
    return 0.0f;
  }
  const Polar p = ToPolar(u1, u2);
  spare_ = p.r * std::sin(p.theta);
  spare_ready_ = true;
  return static_cast<float>(p.r * std::cos(p.theta));
}

void NormalRng::Fill(std::span<float> out) {
  for (float& v : out) v = Draw(/*needed=*/true);
}

void NormalRng::FillWhere(std::span<float> out, std::span<const uint8_t> keep) {
  assert(keep.size() == out.size());
  for (size_t i = 0; i < out.size(); ++i) {
    if (keep[i] != 0) {
      out[i] = Draw(/*needed=*/true);
    } else {
      Draw(/*needed=*/false);
    }
  }
}

}  // namespace mdf
