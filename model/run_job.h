// Synchronous driver of an EngineJob against one model, for tools, tests and
// benchmarks (the server uses its batching scheduler instead).
#ifndef MDF_MODEL_RUN_JOB_H_
#define MDF_MODEL_RUN_JOB_H_

#include "absl/status/status.h"
#include "model/engine_job.h"
#include "model/model.h"

namespace mdf {

// Loops PendingWindows → Model::PredictNoise → Advance until job.done().
// Returns the first PredictNoise error. `ws` must not be null.
absl::Status RunJob(const Model& model, EngineJob& job, ForwardWorkspace* ws);

}  // namespace mdf

#endif  // MDF_MODEL_RUN_JOB_H_
