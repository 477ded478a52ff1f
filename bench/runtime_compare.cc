// The C++ half of bench/compare_runtimes.sh: the engine's batch-1 forward
// at each weight precision, libtorch's (model/train/torch_forward.h, when
// the trainer is built) and the CPU's FMA peak, on one model file and one
// input window, timed in this process. The script interleaves rounds of this
// with rounds of ONNX Runtime (bench/runtimes/ort_bench.js) on the same
// input and the same weights, exported by bench/runtimes/export_onnx.py.
//
//   mdf_runtime_compare prepare --model=M --dir=D [--timesteps=10] [--seed=1]
//     writes D/features.f32 ([1, T, D] float32), D/levels.i32 ([1, T, M]
//     int32), D/engine_fp32_eps.f32 (the engine's fp32 ε̂ of them, [1, T, D])
//     and D/input.json (T, D, M, K, ForwardFlops(T)).
//   mdf_runtime_compare time --model=M --dir=D --seconds=1
//       [--runtimes=fma-peak,engine-fp32,engine-bf16,engine-int8,libtorch]
//     times each runtime for about `seconds` (wall time, one call per
//     sample, median reported) in the order given, and prints one JSON
//     object per line: runtime, median_ms, p10_ms, p90_ms, samples,
//     kernels, and rel_err / max_abs_diff of its ε̂ against
//     engine_fp32_eps.f32 (for fma-peak: avx2_gflops, avx512_gflops).
//
// One thread throughout (libtorch: one intra-op thread). Not a test.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <functional>
#include <iostream>
#include <iterator>
#include <memory>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "bench/fma_peak.h"
#include "model/model.h"
#include "model/weight_precision.h"
#include "nlohmann/json.hpp"

#if MDF_HAVE_TORCH
#include "model/train/torch_forward.h"
#endif

ABSL_FLAG(std::string, model, "", "model file (safetensors)");
ABSL_FLAG(std::string, dir, "", "folder of the input window and outputs");
ABSL_FLAG(int, timesteps, 10, "prepare: window length T (1..t_max)");
ABSL_FLAG(uint64_t, seed, 1, "prepare: seed of the random input window");
ABSL_FLAG(double, seconds, 1.0, "time: seconds per runtime");
ABSL_FLAG(std::string, runtimes,
          "fma-peak,engine-fp32,engine-bf16,engine-int8,libtorch",
          "time: runtimes to time, in this order");

namespace mdf {
namespace {

template <typename T>
absl::Status WriteRaw(const std::string& path, std::span<const T> data) {
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(data.data()),
            static_cast<std::streamsize>(data.size_bytes()));
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", path));
  return absl::OkStatus();
}

template <typename T>
absl::StatusOr<std::vector<T>> ReadRaw(const std::string& path, size_t n) {
  std::ifstream in(path, std::ios::binary);
  std::vector<T> data(n);
  in.read(reinterpret_cast<char*>(data.data()),
          static_cast<std::streamsize>(n * sizeof(T)));
  if (!in || in.peek() != std::char_traits<char>::eof()) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": expected exactly ", n, " values of ", sizeof(T),
                     " bytes (run `prepare` first)"));
  }
  return data;
}

// The input window, as `prepare` wrote it.
struct Window {
  int T = 0;
  std::vector<float> features;  // [T, D]
  std::vector<int32_t> levels;  // [T, M]
  std::vector<float> want;      // [T, D] engine fp32 ε̂.
};

absl::StatusOr<Window> ReadWindow(const ModelConfig& c,
                                  const std::string& dir) {
  std::ifstream meta_in(dir + "/input.json");
  const nlohmann::json meta = nlohmann::json::parse(meta_in, nullptr, false);
  if (meta.is_discarded() || !meta.contains("T")) {
    return absl::InvalidArgumentError(
        absl::StrCat(dir, "/input.json missing (run `prepare` first)"));
  }
  Window w;
  w.T = meta["T"].get<int>();
  const size_t td = size_t(w.T) * c.feature_dim();
  auto features = ReadRaw<float>(dir + "/features.f32", td);
  if (!features.ok()) return features.status();
  auto levels =
      ReadRaw<int32_t>(dir + "/levels.i32", size_t(w.T) * c.num_modalities());
  if (!levels.ok()) return levels.status();
  auto want = ReadRaw<float>(dir + "/engine_fp32_eps.f32", td);
  if (!want.ok()) return want.status();
  w.features = *std::move(features);
  w.levels = *std::move(levels);
  w.want = *std::move(want);
  return w;
}

absl::StatusOr<std::vector<float>> EngineEps(const Model& model,
                                             const Window& w) {
  std::vector<float> eps(w.features.size());
  const WindowRef ref{w.T, w.features.data(), w.levels.data()};
  float* out = eps.data();
  ForwardWorkspace ws;
  if (absl::Status s = model.PredictNoise({&ref, 1}, {&out, 1}, &ws); !s.ok()) {
    return s;
  }
  return eps;
}

absl::Status Prepare(const std::string& path, const std::string& dir) {
  auto model = Model::Load(path);
  if (!model.ok()) return model.status();
  const ModelConfig& c = (*model)->config();
  Window w;
  w.T = absl::GetFlag(FLAGS_timesteps);
  if (w.T < 1 || w.T > c.transformer.t_max) {
    return absl::InvalidArgumentError(
        absl::StrCat("--timesteps must be in [1, ", c.transformer.t_max, "]"));
  }
  std::mt19937_64 rng(absl::GetFlag(FLAGS_seed));
  std::normal_distribution<float> normal;
  std::uniform_int_distribution<int32_t> level(0,
                                               c.schedule.num_train_steps - 1);
  w.features.resize(size_t(w.T) * c.feature_dim());
  for (float& v : w.features) v = normal(rng);
  w.levels.resize(size_t(w.T) * c.num_modalities());
  for (int32_t& v : w.levels) v = level(rng);
  auto eps = EngineEps(**model, w);
  if (!eps.ok()) return eps.status();
  for (absl::Status s : {WriteRaw<float>(dir + "/features.f32", w.features),
                         WriteRaw<int32_t>(dir + "/levels.i32", w.levels),
                         WriteRaw<float>(dir + "/engine_fp32_eps.f32", *eps)}) {
    if (!s.ok()) return s;
  }
  const nlohmann::json meta = {{"T", w.T},
                               {"D", c.feature_dim()},
                               {"M", c.num_modalities()},
                               {"K", c.schedule.num_train_steps},
                               {"forward_flops", (*model)->ForwardFlops(w.T)}};
  std::ofstream(dir + "/input.json") << meta.dump(1) << "\n";
  return absl::OkStatus();
}

struct Timing {
  double median_ms = 0, p10_ms = 0, p90_ms = 0;
  int samples = 0;
};

// Wall time of single calls of `fn` over about `seconds` (after a warm-up),
// so one preempted call moves the median by one sample only.
Timing Time(const std::function<void()>& fn, double seconds) {
  using Clock = std::chrono::steady_clock;
  for (int i = 0; i < 20; ++i) fn();
  std::vector<double> ms;
  const Clock::time_point end =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(seconds));
  while (ms.size() < 20 || Clock::now() < end) {
    const Clock::time_point start = Clock::now();
    fn();
    ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - start)
                     .count());
  }
  std::sort(ms.begin(), ms.end());
  auto at = [&ms](double q) { return ms[size_t(q * (ms.size() - 1))]; };
  return {at(0.5), at(0.1), at(0.9), static_cast<int>(ms.size())};
}

void AddError(std::span<const float> got, std::span<const float> want,
              nlohmann::json* row) {
  double num = 0.0, den = 0.0, max_abs = 0.0;
  for (size_t i = 0; i < want.size(); ++i) {
    const double d = double(got[i]) - want[i];
    num += d * d;
    den += double(want[i]) * want[i];
    max_abs = std::max(max_abs, std::abs(d));
  }
  (*row)["rel_err"] = std::sqrt(num / den);
  (*row)["max_abs_diff"] = max_abs;
}

absl::Status TimeRuntimes(const std::string& path, const std::string& dir) {
  const double seconds = absl::GetFlag(FLAGS_seconds);
  std::shared_ptr<const Model> fp32;
  {
    auto m = Model::Load(path);
    if (!m.ok()) return m.status();
    fp32 = *m;
  }
  auto window = ReadWindow(fp32->config(), dir);
  if (!window.ok()) return window.status();
  const Window& w = *window;
  const std::vector<std::string> names =
      absl::StrSplit(absl::GetFlag(FLAGS_runtimes), ',', absl::SkipEmpty());
  for (const std::string& name : names) {
    nlohmann::json row = {{"runtime", name}};
    if (name == "fma-peak") {
      const bench::FmaPeak peak = bench::MeasureFmaPeak(seconds / 2);
      row["avx2_gflops"] = peak.avx2_gflops;
      row["avx512_gflops"] = peak.avx512_gflops;
      row["fp32_gflops"] = peak.fp32_gflops();
      std::cout << row.dump() << std::endl;
      continue;
    }
    std::vector<float> eps(w.want.size());
    std::function<void()> run;
    // Keeps the model or torch module alive while `run` uses it.
    std::shared_ptr<const void> keep;
    if (name.rfind("engine-", 0) == 0) {
      auto precision = ParseWeightPrecision(name.substr(7));
      if (!precision.ok()) return precision.status();
      auto m = Model::Load(path, {.weight_precision = *precision});
      if (!m.ok()) return m.status();
      auto ws = std::make_shared<ForwardWorkspace>();
      const Model* model = m->get();
      keep = *m;
      row["kernels"] = std::string(KernelSetName(model->kernels()));
      run = [model, ws, &w, &eps] {
        const WindowRef ref{w.T, w.features.data(), w.levels.data()};
        float* out = eps.data();
        if (!model->PredictNoise({&ref, 1}, {&out, 1}, ws.get()).ok()) {
          std::abort();
        }
      };
    } else if (name == "libtorch") {
#if MDF_HAVE_TORCH
      auto t = train::TorchMdfForward::Load(path);
      if (!t.ok()) return t.status();
      std::shared_ptr<train::TorchMdfForward> torch = *std::move(t);
      keep = torch;
      row["kernels"] = "libtorch-cpu-1-thread";
      run = [torch, &w, &eps] {
        if (!torch->Forward(1, w.T, w.features, w.levels, eps).ok()) {
          std::abort();
        }
      };
#else
      row["skipped"] = "built without the trainer (MDF_BUILD_TRAINING=OFF)";
      std::cout << row.dump() << std::endl;
      continue;
#endif
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat("unknown runtime '", name, "'"));
    }
    const Timing t = Time(run, seconds);
    row["median_ms"] = t.median_ms;
    row["p10_ms"] = t.p10_ms;
    row["p90_ms"] = t.p90_ms;
    row["samples"] = t.samples;
    AddError(eps, w.want, &row);
    std::cout << row.dump() << std::endl;
  }
  return absl::OkStatus();
}

}  // namespace
}  // namespace mdf

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "mdf_runtime_compare prepare|time --model=M --dir=D (see "
      "bench/compare_runtimes.sh)");
  const std::vector<char*> args = absl::ParseCommandLine(argc, argv);
  const std::string model = absl::GetFlag(FLAGS_model);
  const std::string dir = absl::GetFlag(FLAGS_dir);
  if (args.size() != 2 || model.empty() || dir.empty()) {
    std::cerr << "usage: " << absl::ProgramUsageMessage() << "\n";
    return 2;
  }
  const std::string command = args[1];
  absl::Status status;
  if (command == "prepare") {
    status = mdf::Prepare(model, dir);
  } else if (command == "time") {
    status = mdf::TimeRuntimes(model, dir);
  } else {
    status = absl::InvalidArgumentError("command must be prepare or time");
  }
  if (!status.ok()) {
    std::cerr << "mdf_runtime_compare: " << status << "\n";
    return 1;
  }
  return 0;
}
