#include "sim_client/closed_loop.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/logging.h"
#include "common/status_macros.h"
#include "sim_client/expert.h"

namespace mdf::sim {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) {
  return std::chrono::duration<double>(d).count();
}

void PackCloud(const pointcloud::PointMatrix& points,
               mdf::v1::PointCloud* out) {
  out->set_num_points(static_cast<uint32_t>(points.rows()));
  out->set_frame_id("base");
  std::string* bytes = out->mutable_xyz();
  bytes->resize(static_cast<size_t>(points.size()) * sizeof(float));
  // PointMatrix is row-major N×3 float: exactly the wire layout (x86 is LE).
  std::memcpy(bytes->data(), points.data(), bytes->size());
}

// FNV-1a, 64-bit.
void Digest(uint64_t& h, const void* data, size_t size) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < size; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ull;
  }
}

bool Corrupts(const CloudCorruption& c) {
  return c.translate_m > 0.0 || c.jitter_m > 0.0 || c.dropout > 0.0;
}

pointcloud::PointMatrix Corrupt(const pointcloud::PointMatrix& in,
                                const CloudCorruption& c,
                                std::mt19937_64& rng) {
  pointcloud::PointMatrix out = in;
  const int n = static_cast<int>(in.rows());
  if (c.dropout > 0.0 && n > 1) {
    std::bernoulli_distribution drop(std::clamp(c.dropout, 0.0, 0.99));
    std::vector<int> kept;
    std::vector<int> dropped;
    for (int i = 0; i < n; ++i) (drop(rng) ? dropped : kept).push_back(i);
    if (kept.empty()) kept.push_back(0);
    std::uniform_int_distribution<size_t> pick(0, kept.size() - 1);
    for (int i : dropped) out.row(i) = in.row(kept[pick(rng)]);
  }
  if (c.jitter_m > 0.0) {
    std::normal_distribution<float> jitter(0.0f,
                                           static_cast<float>(c.jitter_m));
    for (int i = 0; i < n; ++i) {
      for (int k = 0; k < 3; ++k) out(i, k) += jitter(rng);
    }
  }
  if (c.translate_m > 0.0) {
    std::uniform_real_distribution<float> shift(
        -static_cast<float>(c.translate_m), static_cast<float>(c.translate_m));
    const Eigen::RowVector3f offset(shift(rng), shift(rng), shift(rng));
    out.rowwise() += offset;
  }
  return out;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = q * static_cast<double>(v.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(pos));
  const size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

}  // namespace

void PackRawCloud(const pointcloud::PointMatrix& camera_points,
                  const Eigen::Isometry3d& camera_to_base,
                  const std::string& frame_id, mdf::v1::PointCloud* out) {
  PackCloud(camera_points, out);
  out->set_frame_id(frame_id);
  mdf::v1::RigidTransform* t = out->mutable_camera_to_base();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) t->add_rotation(camera_to_base.linear()(i, j));
  }
  for (int i = 0; i < 3; ++i) {
    t->add_translation(camera_to_base.translation()[i]);
  }
}

mdf::v1::Frame ToFrame(const Observation& obs, const Vector6d* last_action,
                       int64_t timestamp_ns, uint64_t frame_seq,
                       const CloudCorruption& corruption, std::mt19937_64& rng,
                       bool raw_cloud) {
  mdf::v1::Frame frame;
  frame.set_timestamp_ns(timestamp_ns);
  frame.set_frame_seq(frame_seq);
  if (raw_cloud) {
    if (obs.raw_camera_cloud.rows() > 0) {
      PackRawCloud(obs.raw_camera_cloud, obs.camera_to_base, kSimCameraFrame,
                   frame.mutable_pcd_partial());
    }
  } else if (obs.pcd_partial_valid) {
    const bool corrupt = Corrupts(corruption);
    PackCloud(
        corrupt ? Corrupt(obs.pcd_partial, corruption, rng) : obs.pcd_partial,
        frame.mutable_pcd_partial());
  }
  mdf::v1::Wrench* w = frame.mutable_wrench();
  w->set_fx(static_cast<float>(obs.wrench[0]));
  w->set_fy(static_cast<float>(obs.wrench[1]));
  w->set_fz(static_cast<float>(obs.wrench[2]));
  w->set_tx(static_cast<float>(obs.wrench[3]));
  w->set_ty(static_cast<float>(obs.wrench[4]));
  w->set_tz(static_cast<float>(obs.wrench[5]));
  w->set_frame_id("ft_sensor");
  for (int i = 0; i < obs.proprio.size(); ++i) {
    frame.mutable_proprio()->add_values(static_cast<float>(obs.proprio[i]));
  }
  if (last_action != nullptr) {
    for (int i = 0; i < 6; ++i) {
      frame.mutable_action()->add_values(static_cast<float>((*last_action)[i]));
    }
  }
  frame.set_reward(static_cast<float>(obs.reward));
  return frame;
}

namespace {
// Leaves out what the server must not get: modalities the session declared
// absent (the robot has no such sensor) and modalities the served model does
// not have (e.g. wrench for a model trained without it).
mdf::v1::Frame ForServer(mdf::v1::Frame frame,
                         const std::vector<std::string>& left_out) {
  for (const std::string& m : left_out) {
    if (m == "wrench") frame.clear_wrench();
    if (m == "pcd_partial") frame.clear_pcd_partial();
    if (m == "proprio") frame.clear_proprio();
    if (m == "reward") frame.clear_reward();
  }
  return frame;
}

// Ground-truth progress after one executed step.
void RecordStep(const Cell& cell, const Vector6d& action, bool trace,
                EpisodeResult& result) {
  const PrivilegedState p = cell.privileged();
  result.final_lateral_error_m = p.lateral_error;
  result.final_depth_m = p.depth;
  result.max_depth_m = std::max(result.max_depth_m, p.depth);
  if (trace) {
    result.trace.push_back(
        {cell.step_count(), p.lateral_error, p.depth, action});
  }
}
}  // namespace

ClosedLoopRunner::ClosedLoopRunner(client::MdfClient* client,
                                   ClosedLoopOptions options,
                                   CellConfig cell_config)
    : client_(client),
      options_(std::move(options)),
      cell_config_(std::move(cell_config)) {}

absl::StatusOr<EpisodeResult> ClosedLoopRunner::RunEpisode(uint64_t seed) {
  if (options_.execute_actions < 1) {
    return absl::InvalidArgumentError("execute_actions must be >= 1");
  }
  if (options_.raw_clouds && Corrupts(options_.corruption)) {
    return absl::InvalidArgumentError(
        "cloud corruption applies to locally preprocessed clouds; it cannot "
        "be combined with raw_clouds");
  }
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<Cell> cell, Cell::Create(cell_config_));
  MDF_RETURN_IF_ERROR(cell->Reset(seed));
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<client::ControlStream> stream,
                       client_->OpenControlStream(options_.session));
  std::vector<std::string> left_out(
      options_.session.absent_modalities().begin(),
      options_.session.absent_modalities().end());
  for (const char* m : {"wrench", "pcd_partial", "proprio", "reward"}) {
    bool in_model = false;
    for (const auto& info : stream->started().model_info().modalities()) {
      in_model |= info.name() == m;
    }
    if (!in_model) left_out.push_back(m);
  }

  EpisodeResult result;
  result.seed = seed;
  std::mt19937_64 rng(seed ^ 0x9E3779B97F4A7C15ull);
  const auto wall_start = Clock::now();
  const int64_t period_ns =
      static_cast<int64_t>(std::llround(1e9 / cell_config_.policy_hz));
  uint64_t frame_seq = 0;
  bool have_action = false;
  Vector6d last_action = Vector6d::Zero();

  while (!cell->done()) {
    MDF_ASSIGN_OR_RETURN(const Observation obs, cell->Observe());
    const uint64_t decision_seq = ++frame_seq;
    // Timestamps are simulated time, so observation age is in sim time.
    const mdf::v1::Frame frame = ForServer(
        ToFrame(obs, have_action ? &last_action : nullptr,
                static_cast<int64_t>(cell->step_count()) * period_ns,
                decision_seq, options_.corruption, rng, options_.raw_clouds),
        left_out);
    const auto sent = Clock::now();
    if (!stream->Send(frame)) break;

    // Only decision frames get chunks; match by frame_seq all the same.
    mdf::v1::ActionChunk chunk;
    bool got = false;
    for (int i = 0; i < options_.max_wait_chunks; ++i) {
      absl::StatusOr<mdf::v1::ActionChunk> next = stream->Read();
      if (!next.ok()) break;
      ++result.chunks_received;
      result.frames_skipped += next->frames_skipped();
      if (next->observation_frame_seq() == decision_seq) {
        chunk = *std::move(next);
        got = true;
        break;
      }
    }
    if (!got) {
      const absl::Status closed = stream->Close();
      return closed.ok() ? absl::InternalError(absl::StrCat(
                               "stream ended before the chunk for frame ",
                               decision_seq))
                         : closed;
    }
    result.chunk_latency_s.push_back(Seconds(Clock::now() - sent));
    result.model_name = chunk.model().name();
    result.model_version = chunk.model().version();

    const int n = std::min<int>(options_.execute_actions, chunk.actions_size());
    for (int i = 0; i < n && !cell->done(); ++i) {
      const auto& values = chunk.actions(i).values();
      if (values.size() != 6) {
        return absl::InternalError(absl::StrCat(
            "chunk action has ", values.size(), " values, expected 6"));
      }
      Vector6d action;
      for (int k = 0; k < 6; ++k) action[k] = values[k];
      Digest(result.action_digest, values.data(), 6 * sizeof(float));
      MDF_RETURN_IF_ERROR(cell->Step(action));
      last_action = cell->last_action();  // as executed (clipped)
      have_action = true;
      RecordStep(*cell, last_action, options_.trace, result);
      if (i + 1 < n && !cell->done()) {
        // Intermediate frame: keeps the server's history window complete;
        // history-only, so the server samples no chunk for it.
        MDF_ASSIGN_OR_RETURN(const Observation mid, cell->Observe());
        if (!stream->SendHistoryOnly(ForServer(
                ToFrame(mid, &last_action,
                        static_cast<int64_t>(cell->step_count()) * period_ns,
                        ++frame_seq, options_.corruption, rng,
                        options_.raw_clouds),
                left_out))) {
          break;
        }
      }
    }
  }
  stream->Cancel();  // Ends the session now; the server reaps it.
  result.success = cell->success();
  result.steps = cell->step_count();
  result.sim_seconds = cell->step_count() / cell_config_.policy_hz;
  result.wall_seconds = Seconds(Clock::now() - wall_start);
  return result;
}

absl::StatusOr<EpisodeResult> RunExpertEpisode(uint64_t seed,
                                               const CellConfig& cell_config) {
  EpisodeResult result;
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<Cell> cell, Cell::Create(cell_config));
  MDF_RETURN_IF_ERROR(cell->Reset(seed));
  Expert expert;
  expert.Reset(*cell, seed);
  const auto wall_start = Clock::now();
  while (!cell->done()) {
    MDF_ASSIGN_OR_RETURN(const Observation obs, cell->Observe());
    (void)obs;  // The expert reads privileged state; observe as the robot.
    MDF_RETURN_IF_ERROR(cell->Step(expert.Act(*cell)));
    RecordStep(*cell, cell->last_action(), false, result);
  }
  result.seed = seed;
  result.success = cell->success();
  result.steps = cell->step_count();
  result.sim_seconds = cell->step_count() / cell_config.policy_hz;
  result.wall_seconds = Seconds(Clock::now() - wall_start);
  result.model_name = "expert";
  return result;
}

Summary Summarize(const std::vector<EpisodeResult>& results) {
  Summary s;
  s.episodes = static_cast<int>(results.size());
  std::vector<double> latencies;
  double insertion = 0.0;
  for (const EpisodeResult& r : results) {
    if (r.success) {
      ++s.successes;
      insertion += r.sim_seconds;
    }
    latencies.insert(latencies.end(), r.chunk_latency_s.begin(),
                     r.chunk_latency_s.end());
  }
  if (s.episodes > 0) {
    // Wilson score interval, z = 1.96 (Wilson 1927).
    const double n = s.episodes;
    const double p = s.successes / n;
    const double z = 1.96;
    const double denom = 1.0 + z * z / n;
    const double centre = (p + z * z / (2 * n)) / denom;
    const double half =
        z * std::sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom;
    s.success_rate = p;
    s.ci95_low = std::max(0.0, centre - half);
    s.ci95_high = std::min(1.0, centre + half);
  }
  if (s.successes > 0) s.mean_insertion_s = insertion / s.successes;
  s.latency_p50_s = Percentile(latencies, 0.50);
  s.latency_p99_s = Percentile(latencies, 0.99);
  s.latency_max_s = Percentile(latencies, 1.0);
  return s;
}

nlohmann::json ReportJson(const ClosedLoopOptions& options,
                          const std::vector<EpisodeResult>& results,
                          const Summary& summary) {
  nlohmann::json episodes = nlohmann::json::array();
  for (const EpisodeResult& r : results) {
    nlohmann::json trace = nlohmann::json::array();
    for (const StepTrace& t : r.trace) {
      trace.push_back({{"step", t.step},
                       {"lateral_error_m", t.lateral_error_m},
                       {"depth_m", t.depth_m},
                       {"action", std::vector<double>(t.action.data(),
                                                      t.action.data() + 6)}});
    }
    episodes.push_back(
        {{"seed", r.seed},
         {"success", r.success},
         {"steps", r.steps},
         {"sim_seconds", r.sim_seconds},
         {"wall_seconds", r.wall_seconds},
         {"chunks", r.chunks_received},
         {"frames_skipped", r.frames_skipped},
         {"latency_p50_s", Percentile(r.chunk_latency_s, 0.5)},
         {"latency_p99_s", Percentile(r.chunk_latency_s, 0.99)},
         {"chunk_latency_s", r.chunk_latency_s},
         {"final_lateral_error_m", r.final_lateral_error_m},
         {"final_depth_m", r.final_depth_m},
         {"max_depth_m", r.max_depth_m},
         {"model", r.model_name},
         {"model_version", r.model_version},
         {"action_digest", absl::StrFormat("%016x", r.action_digest)},
         {"trace", trace}});
  }
  const auto& so = options.session;
  std::vector<std::string> absent(so.absent_modalities().begin(),
                                  so.absent_modalities().end());
  return {{"options",
           {{"history", so.history()},
            {"horizon", so.horizon()},
            {"mode", mdf::v1::SampleMode_Name(so.mode())},
            {"steps", so.sampling().steps()},
            {"eta", so.sampling().eta()},
            {"estimate_state", so.estimate_state()},
            {"absent_modalities", absent},
            {"execute_actions", options.execute_actions},
            {"raw_clouds", options.raw_clouds},
            {"sampling_seed", so.sampling().has_seed()
                                  ? nlohmann::json(so.sampling().seed())
                                  : nlohmann::json(nullptr)},
            {"pcd_translate_m", options.corruption.translate_m},
            {"pcd_jitter_m", options.corruption.jitter_m},
            {"pcd_dropout", options.corruption.dropout}}},
          {"summary",
           {{"episodes", summary.episodes},
            {"successes", summary.successes},
            {"success_rate", summary.success_rate},
            {"ci95", {summary.ci95_low, summary.ci95_high}},
            {"mean_insertion_s", summary.mean_insertion_s},
            {"chunk_latency_p50_s", summary.latency_p50_s},
            {"chunk_latency_p99_s", summary.latency_p99_s},
            {"chunk_latency_max_s", summary.latency_max_s}}},
          {"episodes", episodes}};
}

}  // namespace mdf::sim
