// The seam between the model and the serving scheduler: a request expressed
// as a sequence of batched forward passes.
//
// A job (a DDIM sample, an anomaly sweep) asks for the network's ε prediction
// on some windows, consumes the predictions, and repeats until done. The
// server's continuous-batching scheduler gathers the pending windows of every
// in-flight job into one Model::PredictNoise call, so jobs at different
// denoising steps share a forward pass. Jobs know nothing about batching,
// threads or gRPC.
//
// Thread-safety: a job is owned and driven by one thread at a time.
#ifndef MDF_MODEL_ENGINE_JOB_H_
#define MDF_MODEL_ENGINE_JOB_H_

#include <cstdint>
#include <span>

namespace mdf {

// One window of a batched forward pass. Points into memory owned by the job;
// valid until the job's next Advance() call or destruction.
struct WindowRef {
  // T_b, 1 <= T_b <= t_max.
  int num_timesteps = 0;
  // [T_b, D] row-major normalized features (D = ModelConfig::feature_dim()).
  const float* features = nullptr;
  // [T_b, M] row-major noise level per cell, 0 <= level < K.
  const int32_t* levels = nullptr;
};

class EngineJob {
 public:
  virtual ~EngineJob() = default;

  // True once the result is ready; no more windows are requested.
  virtual bool done() const = 0;

  // Windows to run next. REQUIRES: !done(). Stable until Advance().
  virtual std::span<const WindowRef> PendingWindows() const = 0;

  // Consumes ε̂ for every pending window, in order: eps[i] is
  // [T_i, D] row-major for PendingWindows()[i]. Advances one step.
  virtual void Advance(std::span<const float* const> eps) = 0;

  // Forward passes still needed (for scheduling and progress), >= 0.
  virtual int remaining_steps() const = 0;
};

}  // namespace mdf

#endif  // MDF_MODEL_ENGINE_JOB_H_
