#include "sim_client/eval_stats.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace mdf::sim {
namespace {

std::vector<double> Finite(const std::vector<double>& v) {
  std::vector<double> out;
  out.reserve(v.size());
  for (double x : v) {
    if (!std::isnan(x)) out.push_back(x);
  }
  return out;
}

}  // namespace

Interval WilsonInterval(int successes, int n, double z) {
  if (n <= 0) return {0.0, 1.0};
  const double p = static_cast<double>(successes) / n;
  const double denom = 1.0 + z * z / n;
  const double centre = (p + z * z / (2.0 * n)) / denom;
  const double half =
      z * std::sqrt(p * (1 - p) / n + z * z / (4.0 * n * n)) / denom;
  return {std::max(0.0, centre - half), std::min(1.0, centre + half)};
}

double Auroc(const std::vector<double>& negatives,
             const std::vector<double>& positives) {
  std::vector<double> neg = Finite(negatives);
  const std::vector<double> pos = Finite(positives);
  if (neg.empty() || pos.empty()) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  std::sort(neg.begin(), neg.end());
  double wins = 0.0;
  for (double p : pos) {
    const auto lo = std::lower_bound(neg.begin(), neg.end(), p);
    const auto hi = std::upper_bound(lo, neg.end(), p);
    wins += static_cast<double>(lo - neg.begin()) + 0.5 * (hi - lo);
  }
  return wins / (static_cast<double>(neg.size()) * pos.size());
}

double FalseAlarmAtDetection(const std::vector<double>& negatives,
                             const std::vector<double>& positives,
                             double detection) {
  const std::vector<double> neg = Finite(negatives);
  std::vector<double> pos = Finite(positives);
  if (neg.empty() || pos.empty()) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  std::sort(pos.begin(), pos.end());
  // Scores >= pos[k] are n - k of n; the largest k with n - k >= detection·n.
  const int n = static_cast<int>(pos.size());
  const int k = std::clamp(
      static_cast<int>(std::floor((1.0 - detection) * n + 1e-9)), 0, n - 1);
  const double threshold = pos[k];
  const auto flagged = std::count_if(neg.begin(), neg.end(),
                                     [&](double s) { return s >= threshold; });
  return static_cast<double>(flagged) / neg.size();
}

Crossing FirstCrossing(const std::vector<double>& x,
                       const std::vector<double>& y, double level) {
  Crossing c;
  for (size_t i = 0; i < x.size() && i < y.size(); ++i) {
    if (y[i] < level) continue;
    if (i == 0) {
      c.below_range = true;
      return c;
    }
    const double f = (level - y[i - 1]) / (y[i] - y[i - 1]);
    const double lx =
        std::log(x[i - 1]) + f * (std::log(x[i]) - std::log(x[i - 1]));
    c.x = std::exp(lx);
    return c;
  }
  return c;
}

}  // namespace mdf::sim
