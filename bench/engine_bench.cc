// Eigen engine benchmarks on the reference config:
// d_model 256, 4 layers, 4 heads, FFN 1024, T = 10, modalities
// 64/64/6/6/16/1, random weights. Single thread throughout.
//
//   build-model/bench/mdf_engine_bench --benchmark_counters_tabular=true
//
// BM_Precision* time the fp32 / bf16 / int8 weight paths side by side (see
// there for the interleaved command).
//
// With MDF_HAVE_TORCH (bench/CMakeLists.txt links mdf_train when the trainer
// is built) the libtorch forward of model/train/torch_forward.h runs on the
// same weights in the same process, one intra-op thread.
#include <benchmark/benchmark.h>

#include <cmath>
#include <cstdlib>
#include <map>
#include <memory>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "bench/fma_peak.h"
#include "bench/reference.h"
#include "model/anomaly_job.h"
#include "model/model.h"
#include "model/random_init.h"
#include "model/run_job.h"
#include "model/sampling_job.h"
#include "model/weight_precision.h"

#include "model/monitor_calibration.h"

#if MDF_HAVE_TORCH
#include <algorithm>
#include <string>

#include "model/model_file.h"
#include "model/train/torch_forward.h"
#endif

namespace mdf {
namespace {

using bench::PolicySpec;
using bench::ReferenceModel;

struct Batch {
  std::vector<std::vector<float>> features, eps;
  std::vector<std::vector<int32_t>> levels;
  std::vector<WindowRef> refs;
  std::vector<float*> out;
};

Batch MakeBatch(const Model& model, int batch, int T) {
  const int D = model.config().feature_dim();
  const int M = model.config().num_modalities();
  std::mt19937_64 rng(7);
  std::normal_distribution<float> normal;
  std::uniform_int_distribution<int32_t> level(0, 999);
  Batch b;
  for (int i = 0; i < batch; ++i) {
    b.features.emplace_back(size_t(T) * D);
    for (float& v : b.features.back()) v = normal(rng);
    b.levels.emplace_back(size_t(T) * M);
    for (int32_t& v : b.levels.back()) v = level(rng);
    b.eps.emplace_back(size_t(T) * D);
  }
  for (int i = 0; i < batch; ++i) {
    b.refs.push_back({T, b.features[i].data(), b.levels[i].data()});
    b.out.push_back(b.eps[i].data());
  }
  return b;
}

// The CPU's single-core fp32 FMA ceiling (bench/fma_peak.h), to read the
// GFLOP/s counters below against.
void BM_FmaPeak(benchmark::State& state) {
  bench::FmaPeak peak;
  for (auto _ : state) peak = bench::MeasureFmaPeak(0.25);
  state.counters["avx2_GFLOP/s"] = peak.avx2_gflops;
  state.counters["avx512_GFLOP/s"] = peak.avx512_gflops;
}
BENCHMARK(BM_FmaPeak)->Iterations(1)->Unit(benchmark::kMillisecond);

void BM_Forward(benchmark::State& state) {
  const Model& model = ReferenceModel();
  const int batch = static_cast<int>(state.range(0)), T = 10;
  Batch b = MakeBatch(model, batch, T);
  ForwardWorkspace ws;
  for (auto _ : state) {
    if (!model.PredictNoise(b.refs, b.out, &ws).ok()) std::abort();
    benchmark::DoNotOptimize(b.eps[0][0]);
  }
  const double flops = model.ForwardFlops(T) * batch;
  state.counters["GFLOP/s"] = benchmark::Counter(
      flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  // Seconds per window (printed with an SI prefix, e.g. 1.02m = 1.02 ms).
  state.counters["s/window"] =
      benchmark::Counter(batch, benchmark::Counter::kIsIterationInvariantRate |
                                    benchmark::Counter::kInvert);
}
BENCHMARK(BM_Forward)
    ->ArgName("batch")
    ->Arg(1)
    ->Arg(4)
    ->Arg(8)
    ->Arg(32)
    ->Unit(benchmark::kMillisecond);

void BM_PolicySample(benchmark::State& state) {
  const Model& model = ReferenceModel();
  const int steps = static_cast<int>(state.range(0));
  ForwardWorkspace ws;
  for (auto _ : state) {
    auto job = DdimSampleJob::Create(model, PolicySpec(model.config(), steps));
    if (!job.ok() || !RunJob(model, **job, &ws).ok()) std::abort();
    benchmark::DoNotOptimize((*job)->result()[0]);
  }
  state.counters["GFLOP/s"] =
      benchmark::Counter(model.ForwardFlops(10) * steps * 1e-9,
                         benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_PolicySample)
    ->ArgName("steps")
    ->Arg(50)
    ->Arg(200)
    ->Unit(benchmark::kMillisecond);

std::vector<float> Cloud(int n) {
  std::mt19937_64 rng(11);
  std::normal_distribution<float> normal(0.0f, 0.05f);
  std::vector<float> xyz(size_t(n) * 3);
  for (float& v : xyz) v = normal(rng);
  return xyz;
}

void BM_EncodeCloud(benchmark::State& state) {
  const Model& model = ReferenceModel();
  const int n = static_cast<int>(state.range(0));
  const std::vector<float> xyz = Cloud(n);
  for (auto _ : state) {
    auto z = model.EncodeCloud(0, xyz, n);
    if (!z.ok()) std::abort();
    benchmark::DoNotOptimize((*z)[0]);
  }
  const auto& w = PcdConfig::kEncoderWidths;
  const double flops =
      2.0 * n * (3 * w[0] + w[0] * w[1] + w[1] * w[2]) + 2.0 * w[2] * 64;
  state.counters["GFLOP/s"] = benchmark::Counter(
      flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_EncodeCloud)
    ->ArgName("points")
    ->Arg(512)
    ->Unit(benchmark::kMillisecond);

void BM_DecodeCloud(benchmark::State& state) {
  const Model& model = ReferenceModel();
  const int n = 512, steps = static_cast<int>(state.range(0));
  const std::vector<float> z(64, 0.2f);
  for (auto _ : state) {
    auto xyz = model.DecodeCloud(0, z, n, steps, 0.0f, 5);
    if (!xyz.ok()) std::abort();
    benchmark::DoNotOptimize((*xyz)[0]);
  }
  const double H = model.config().pcd.decoder_hidden_dim;
  const double flops = 2.0 * steps * n * (3 * H + 2 * H * H + 3 * H);
  state.counters["GFLOP/s"] = benchmark::Counter(
      flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_DecodeCloud)
    ->ArgName("steps")
    ->Arg(50)
    ->Unit(benchmark::kMillisecond);

// The config's default anomaly sweep (4 levels × 4 draws) over T = 10:
// 960 windows in one forward.
void BM_AnomalySweep(benchmark::State& state) {
  const Model& model = ReferenceModel();
  const int T = 10;
  AnomalySpec spec;
  spec.num_timesteps = T;
  spec.values.assign(size_t(T) * model.config().feature_dim(), 0.1f);
  spec.mode =
      state.range(0) == 0 ? AnomalyMode::kSweeping : AnomalyMode::kGlobal;
  ForwardWorkspace ws;
  int windows = 0;
  for (auto _ : state) {
    auto job = AnomalyJob::Create(model, spec);
    if (!job.ok() || !RunJob(model, **job, &ws).ok()) std::abort();
    windows = (*job)->num_windows();
    benchmark::DoNotOptimize((*job)->result().argmax_t);
  }
  state.counters["windows"] = windows;
  state.counters["GFLOP/s"] =
      benchmark::Counter(model.ForwardFlops(T) * windows * 1e-9,
                         benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_AnomalySweep)
    ->ArgName("global")
    ->Arg(0)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond);

// Live monitoring: the newest frame of a window of T = h frames,
// the robot's default monitored modalities (pcd_partial, wrench, proprio,
// reward: everything it sends but the action), 4 levels × 4 draws = 64
// windows — the per-frame cost a monitored session adds.
void BM_MonitorNewestFrame(benchmark::State& state) {
  const Model& model = ReferenceModel();
  const ModelConfig& c = model.config();
  const int T = static_cast<int>(state.range(0));
  const int M = c.num_modalities();
  std::vector<uint8_t> available(size_t(T) * M, 1);
  std::vector<bool> score(M, true);
  for (int t = 0; t < T; ++t)
    available[t * M + *c.ModalityIndex("pcd_full")] = 0;
  score[*c.ModalityIndex("action")] = false;
  ForwardWorkspace ws;
  int windows = 0;
  for (auto _ : state) {
    AnomalySpec spec = NewestFrameSpec(
        c, T, std::vector<float>(size_t(T) * c.feature_dim(), 0.1f), available,
        score, {}, 0, 1);
    auto job = AnomalyJob::Create(model, std::move(spec));
    if (!job.ok() || !RunJob(model, **job, &ws).ok()) std::abort();
    windows = (*job)->num_windows();
    benchmark::DoNotOptimize((*job)->result().argmax_t);
  }
  state.counters["windows"] = windows;
  state.counters["GFLOP/s"] =
      benchmark::Counter(model.ForwardFlops(T) * windows * 1e-9,
                         benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_MonitorNewestFrame)
    ->ArgName("T")
    ->Arg(2)
    ->Arg(4)
    ->Unit(benchmark::kMillisecond);

// ---------------------------------------------------------------------------
// Weight precisions side by side (model/weight_precision.h): the fp32, bf16
// and int8 kernels on the same weights and inputs, in one process. Run them
// with interleaved repetitions so machine load hits all three alike:
//   mdf_engine_bench --benchmark_filter=Precision --benchmark_repetitions=5
//     --benchmark_enable_random_interleaving=true
// The label names the kernels that ran (a precision the CPU lacks runs
// fp32); rel_err_vs_fp32 is ‖y - y_fp32‖ / ‖y_fp32‖ of the timed output.
// MDF_BENCH_MODEL=<model.safetensors> times that file's weights instead of
// the reference model (its config must have the PolicySpec modalities).
const Model& PrecisionModel(int precision) {
  const WeightPrecision p = static_cast<WeightPrecision>(precision);
  const char* path = std::getenv("MDF_BENCH_MODEL");
  if (path == nullptr || *path == 0) return ReferenceModel(p);
  static std::map<int, std::shared_ptr<const Model>> loaded;
  auto it = loaded.find(precision);
  if (it == loaded.end()) {
    auto m = Model::Load(path, {.weight_precision = p});
    if (!m.ok()) std::abort();
    it = loaded.emplace(precision, *m).first;
  }
  return *it->second;
}

double RelativeError(std::span<const float> got, std::span<const float> want) {
  double num = 0.0, den = 0.0;
  for (size_t i = 0; i < want.size(); ++i) {
    num += (double(got[i]) - want[i]) * (double(got[i]) - want[i]);
    den += double(want[i]) * want[i];
  }
  return std::sqrt(num / den);
}

void BM_PrecisionForward(benchmark::State& state) {
  const Model& model = PrecisionModel(static_cast<int>(state.range(0)));
  const Model& fp32 = PrecisionModel(static_cast<int>(WeightPrecision::kFp32));
  const int batch = static_cast<int>(state.range(1)), T = 10;
  Batch b = MakeBatch(model, batch, T);
  ForwardWorkspace ws;
  if (!fp32.PredictNoise(b.refs, b.out, &ws).ok()) std::abort();
  std::vector<float> want;
  for (const auto& e : b.eps) want.insert(want.end(), e.begin(), e.end());
  for (auto _ : state) {
    if (!model.PredictNoise(b.refs, b.out, &ws).ok()) std::abort();
    benchmark::DoNotOptimize(b.eps[0][0]);
  }
  std::vector<float> got;
  for (const auto& e : b.eps) got.insert(got.end(), e.begin(), e.end());
  state.SetLabel(std::string(KernelSetName(model.kernels())));
  state.counters["rel_err_vs_fp32"] = RelativeError(got, want);
  state.counters["GFLOP/s"] =
      benchmark::Counter(model.ForwardFlops(T) * batch * 1e-9,
                         benchmark::Counter::kIsIterationInvariantRate);
  state.counters["s/window"] =
      benchmark::Counter(batch, benchmark::Counter::kIsIterationInvariantRate |
                                    benchmark::Counter::kInvert);
}
BENCHMARK(BM_PrecisionForward)
    ->ArgNames({"precision", "batch"})
    ->ArgsProduct({{static_cast<int>(WeightPrecision::kFp32),
                    static_cast<int>(WeightPrecision::kBf16),
                    static_cast<int>(WeightPrecision::kInt8)},
                   {1, 8}})
    ->Unit(benchmark::kMillisecond);

// The policy sample's target cells (PolicySpec roles), after RunJob.
std::vector<float> PolicyTargets(const Model& model, int steps,
                                 ForwardWorkspace* ws) {
  const ModelConfig& c = model.config();
  const SampleSpec spec = PolicySpec(c, steps);
  auto job = DdimSampleJob::Create(model, spec);
  if (!job.ok() || !RunJob(model, **job, ws).ok()) std::abort();
  std::vector<float> out;
  const int M = c.num_modalities(), D = c.feature_dim();
  for (int t = 0; t < spec.num_timesteps; ++t) {
    for (int m = 0; m < M; ++m) {
      if (spec.roles[size_t(t) * M + m] != CellRole::kTarget) continue;
      const auto x = (*job)->result().subspan(
          size_t(t) * D + c.feature_offset(m), c.modalities[m].feature_dim);
      out.insert(out.end(), x.begin(), x.end());
    }
  }
  return out;
}

void BM_PrecisionPolicySample(benchmark::State& state) {
  const Model& model = PrecisionModel(static_cast<int>(state.range(0)));
  const Model& fp32 = PrecisionModel(static_cast<int>(WeightPrecision::kFp32));
  const int steps = static_cast<int>(state.range(1));
  ForwardWorkspace ws;
  for (auto _ : state) {
    auto job = DdimSampleJob::Create(model, PolicySpec(model.config(), steps));
    if (!job.ok() || !RunJob(model, **job, &ws).ok()) std::abort();
    benchmark::DoNotOptimize((*job)->result()[0]);
  }
  state.SetLabel(std::string(KernelSetName(model.kernels())));
  state.counters["rel_err_vs_fp32"] = RelativeError(
      PolicyTargets(model, steps, &ws), PolicyTargets(fp32, steps, &ws));
  state.counters["GFLOP/s"] =
      benchmark::Counter(model.ForwardFlops(10) * steps * 1e-9,
                         benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_PrecisionPolicySample)
    ->ArgNames({"precision", "steps"})
    ->ArgsProduct({{static_cast<int>(WeightPrecision::kFp32),
                    static_cast<int>(WeightPrecision::kBf16),
                    static_cast<int>(WeightPrecision::kInt8)},
                   {200}})
    ->Unit(benchmark::kMillisecond);

#if MDF_HAVE_TORCH
// ---------------------------------------------------------------------------
// libtorch on the same weights: the reference model is written to a file
// once and loaded by both engines.
train::TorchMdfForward& ReferenceTorch() {
  static const std::unique_ptr<train::TorchMdfForward> torch = [] {
    ModelConfig config = ReferenceConfig();
    const std::string path = "/tmp/mdf_engine_bench_reference.safetensors";
    if (!WriteModelFile(path, config, RandomWeights(config, 1)).ok()) {
      std::abort();
    }
    auto t = train::TorchMdfForward::Load(path);
    if (!t.ok()) std::abort();
    return std::move(*t);
  }();
  return *torch;
}

void BM_TorchForward(benchmark::State& state) {
  const Model& model = ReferenceModel();
  train::TorchMdfForward& torch = ReferenceTorch();
  const int batch = static_cast<int>(state.range(0)), T = 10;
  Batch b = MakeBatch(model, batch, T);
  std::vector<float> features,
      eps(size_t(batch) * T * model.config().feature_dim());
  std::vector<int32_t> levels;
  for (int i = 0; i < batch; ++i) {
    features.insert(features.end(), b.features[i].begin(), b.features[i].end());
    levels.insert(levels.end(), b.levels[i].begin(), b.levels[i].end());
  }
  for (auto _ : state) {
    if (!torch.Forward(batch, T, features, levels, eps).ok()) std::abort();
    benchmark::DoNotOptimize(eps[0]);
  }
  // Same weights, same inputs: how far apart are the two engines?
  ForwardWorkspace ws;
  if (!model.PredictNoise(b.refs, b.out, &ws).ok()) std::abort();
  double diff = 0.0;
  const size_t per = b.eps[0].size();
  for (int i = 0; i < batch; ++i) {
    for (size_t j = 0; j < per; ++j) {
      diff = std::max(diff, double(std::abs(eps[i * per + j] - b.eps[i][j])));
    }
  }
  state.counters["max_abs_diff_vs_eigen"] = diff;
  state.counters["GFLOP/s"] =
      benchmark::Counter(model.ForwardFlops(T) * batch * 1e-9,
                         benchmark::Counter::kIsIterationInvariantRate);
  state.counters["s/window"] =
      benchmark::Counter(batch, benchmark::Counter::kIsIterationInvariantRate |
                                    benchmark::Counter::kInvert);
}
BENCHMARK(BM_TorchForward)
    ->ArgName("batch")
    ->Arg(1)
    ->Arg(32)
    ->Unit(benchmark::kMillisecond);
#endif  // MDF_HAVE_TORCH

}  // namespace
}  // namespace mdf

BENCHMARK_MAIN();
