#include "model/run_job.h"

#include <vector>

#include "common/status_macros.h"

namespace mdf {

absl::Status RunJob(const Model& model, EngineJob& job, ForwardWorkspace* ws) {
  const int D = model.config().feature_dim();
  std::vector<std::vector<float>> eps;
  std::vector<float*> out;
  std::vector<const float*> in;
  while (!job.done()) {
    const std::span<const WindowRef> windows = job.PendingWindows();
    eps.resize(windows.size());
    out.resize(windows.size());
    in.resize(windows.size());
    for (size_t i = 0; i < windows.size(); ++i) {
      eps[i].resize(size_t(windows[i].num_timesteps) * D);
      out[i] = eps[i].data();
      in[i] = eps[i].data();
    }
    MDF_RETURN_IF_ERROR(model.PredictNoise(windows, out, ws));
    job.Advance(in);
  }
  return absl::OkStatus();
}

}  // namespace mdf
