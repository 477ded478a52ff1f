// The per-modality anomaly-score plot of one monitored episode (issue 8
// item 5): reads an mdf_sim_client report (sim_client/closed_loop.h
// ReportJson, episodes[i].monitoring.scores) and lays out its z-scores (or
// log10 raw scores) over control steps with the injection, the alert
// threshold and the raised alerts marked. `mdf_sim plot-scores` writes it as
// PNG.
//
// Thread-safety: free functions.
#ifndef MDF_SIM_CLIENT_SCORE_PLOT_H_
#define MDF_SIM_CLIENT_SCORE_PLOT_H_

#include <string>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "sim_client/plot.h"

namespace mdf::sim {

struct ScorePlotOptions {
  int episode = 0;    // Index into report["episodes"].
  bool raw = false;   // log10 of the raw KL instead of z-scores.
  std::string title;  // Empty = "<injection> episode, seed <s>".
};

// INVALID_ARGUMENT when the episode does not exist or was not monitored
// with recorded scores (mdf_sim_client --monitor --record_scores).
absl::StatusOr<PlotSpec> EpisodeScorePlot(const nlohmann::json& report,
                                          const ScorePlotOptions& options);

// Colour of a modality's series (fixed per name, so plots compare).
Rgb ModalityColor(const std::string& modality);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_SCORE_PLOT_H_
