// The anomaly magnitude sweep (mdf_offline_eval sweep; RESULTS.md Table 2
// and "Anomaly sweeps"): for every anomaly kind (sim_client/
// anomaly_injection.h) and magnitude, windows of held-out demonstrations with
// one injected anomaly each, scored by MDF sweeping, MDF global and the
// reconstruction baseline, under the deployment rules:
//
//   - no privileged modality in the window: the frames carry neither
//     pcd_full nor the reward (a real cell measures neither), so every method
//     scores and conditions on pcd_partial, wrench, action and proprio only;
//   - z-scores from nominal statistics only, never from the evaluation
//     windows: sweeping uses the model file's per-modality anomaly_nominal
//     (the only offline ScoreAnomaly calibration a file carries); global and
//     reconstruction, which the file does not calibrate, use per-modality
//     statistics of their own scores on nominal windows of separate
//     calibration demonstrations. "sweeping_calset" reports sweeping with
//     the calibration-set statistics too, so the two sources compare;
//   - localization = argmax cell of the z-map; Time is right when its frame
//     is one the anomaly changed, Time-Mod when its modality is right too;
//   - detection: window score = max of the z-map over scored cells; AUROC
//     and the false-alarm rate at 95 % detection against nominal windows
//     (the same positions, nothing injected).
//
// Windows of one kind share their positions, onsets and random draws
// across magnitudes (common random numbers), so a curve's steps come from
// the magnitude, not from new windows.
//
// Thread-safety: one client call at a time.
#ifndef MDF_SIM_CLIENT_ANOMALY_SWEEP_H_
#define MDF_SIM_CLIENT_ANOMALY_SWEEP_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/mdf_client.h"
#include "nlohmann/json.hpp"
#include "sim_client/anomaly_injection.h"
#include "sim_client/dataset.h"
#include "sim_client/render.h"

namespace mdf::sim {

// Six or more magnitudes per kind, from below noise to obvious.
std::vector<double> DefaultSweepMagnitudes(AnomalyKind kind);
// The Table 2 operating point per kind (one of the default magnitudes).
double DefaultOperatingPoint(AnomalyKind kind);

// Nominal mean/std of one modality's raw score.
struct NominalStat {
  double mean = 0.0;
  double std = 1.0;
};

struct AnomalySweepOptions {
  // Empty = all. A kind's windows are seeded by its index in this list,
  // so a run reproduces with the same list.
  std::vector<AnomalyKind> kinds;
  std::map<AnomalyKind, std::vector<double>> magnitudes;  // missing = default
  std::map<AnomalyKind, double> operating_point;          // missing = default
  int windows_per_point = 24;    // injected windows per (kind, magnitude)
  int nominal_windows = 96;      // for AUROC and false alarms
  int calibration_windows = 48;  // from the calibration demos
  int window_length = 10;        // T
  uint64_t seed = 0;
  int draws = 0;            // ScoreAnomaly draws (0 = model default)
  std::vector<int> levels;  // ScoreAnomaly levels (empty = model default)
  bool reconstruction = true;
  int reconstruction_steps = 10;
  // Wrench kinds: contact = the force this far (N) from its first reading.
  double contact_force_n = 3.0;
  // Wrench kinds: the phase of the onset frame. Uniform windows are mostly
  // free motion (contact is the last few frames of a demo), so kContact
  // draws windows until the onset is in contact; such kinds are reported as
  // "<kind>@contact" ("@free" for kFree).
  enum class Phase { kAny, kFree, kContact };
  Phase wrench_phase = Phase::kAny;
};

// Runs the sweep. `evaluation` are held-out demos (windows and nominal
// windows), `calibration` other nominal demos (the nominal scales of the
// magnitudes and the global/reconstruction statistics), `file_nominal` the
// model file's anomaly_nominal per modality name (sweeping's z). JSON:
// options, calibration, per kind the magnitudes with Time / Time-Mod
// (Wilson 95 %), AUROC and false alarms at 95 % detection per method, the
// 50 % Time-Mod crossing per method, the Table 2 rows, and per-window
// records.
absl::StatusOr<nlohmann::json> RunAnomalySweep(
    client::MdfClient& client, const std::vector<EpisodeRecord>& evaluation,
    const std::vector<EpisodeRecord>& calibration,
    const std::map<std::string, NominalStat>& file_nominal,
    const AnomalySweepOptions& options);

// One kind's curves from a sweep report: Time-Mod (top) and Time (bottom)
// accuracy in % against log10 magnitude, per method with its Wilson band.
// INVALID_ARGUMENT if the report has no such kind.
absl::StatusOr<RgbImage> SweepPlot(const nlohmann::json& report,
                                   const std::string& kind);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_ANOMALY_SWEEP_H_
