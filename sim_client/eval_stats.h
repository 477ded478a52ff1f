// Small statistics for the offline evaluations: binomial intervals,
// detection metrics of a window score, and where an accuracy curve crosses
// a level. Pure functions on plain vectors, so each is unit-tested alone.
//
// Thread-safety: free functions.
#ifndef MDF_SIM_CLIENT_EVAL_STATS_H_
#define MDF_SIM_CLIENT_EVAL_STATS_H_

#include <optional>
#include <vector>

namespace mdf::sim {

struct Interval {
  double low = 0.0;
  double high = 0.0;
};

// Wilson score interval of successes/n at z (1.96 = 95 %; Wilson 1927).
// n = 0 gives [0, 1].
Interval WilsonInterval(int successes, int n, double z = 1.96);

// Area under the ROC curve of "positive scores above negative ones": the
// Mann-Whitney probability P(pos > neg) + P(pos = neg) / 2. NaN scores are
// skipped; an empty side gives NaN.
double Auroc(const std::vector<double>& negatives,
             const std::vector<double>& positives);

// False-alarm rate at a detection rate: the threshold is the highest one
// that still flags at least `detection` of the positives (score >= it); the
// result is the share of negatives flagged at that threshold. NaN scores are
// skipped; an empty side gives NaN.
double FalseAlarmAtDetection(const std::vector<double>& negatives,
                             const std::vector<double>& positives,
                             double detection = 0.95);

// Where a curve sampled at ascending x first reaches `level`, interpolated
// linearly in log(x) between the two samples around it (x > 0).
struct Crossing {
  std::optional<double> x;   // unset: never reached, or reached at x[0]
  bool below_range = false;  // already >= level at the smallest x
};
// REQUIRES: x ascending, x.size() == y.size().
Crossing FirstCrossing(const std::vector<double>& x,
                       const std::vector<double>& y, double level = 0.5);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_EVAL_STATS_H_
