// The data-parallel trainer's per-step collective alone: one sum all-reduce
// of N floats (model/train/distributed.h, Gloo over a TCPStore rendezvous)
// between W ranks, one benchmark thread per rank, on 127.0.0.1. With no
// training around it this is the transfer and reduction cost, without the
// wait for a slower rank that the trainer's own all-reduce time includes.
//
//   build/bench/mdf_allreduce_bench --benchmark_counters_tabular=true
//
// Args: floats per all-reduce (879 000: the default-size MDF's 3.516 MB of
// gradients, as its summary line reports; 16 384: a small model).
// Threads: ranks.
#include <benchmark/benchmark.h>

#include <condition_variable>
#include <memory>
#include <mutex>
#include <vector>

#include "model/train/distributed.h"
#include "tests/model/train/loopback_port.h"

namespace mdf::train {
namespace {

// The same free port for every rank (thread) of one benchmark run: a
// reusable barrier that hands out the port the first arrival picked.
int SharedPort(int world_size) {
  static std::mutex mu;
  static std::condition_variable cv;
  static int arrived = 0, generation = 0, port = 0;
  std::unique_lock<std::mutex> lock(mu);
  const int gen = generation;
  if (arrived == 0) port = testing::FreeLoopbackPort();
  const int mine = port;
  if (++arrived == world_size) {
    arrived = 0;
    ++generation;
    cv.notify_all();
  } else {
    cv.wait(lock, [&] { return generation != gen; });
  }
  return mine;
}

void BM_AllReduceSum(benchmark::State& state) {
  DistOptions o;
  o.world_size = state.threads();
  o.rank = state.thread_index();
  o.master_port = SharedPort(o.world_size);
  o.interface = "lo";
  o.timeout = absl::Seconds(60);
  auto group = ProcessGroup::Connect(o);
  if (!group.ok()) {
    state.SkipWithError(group.status().ToString().c_str());
    return;
  }
  std::vector<float> values(state.range(0), 1.0f);
  for (auto _ : state) {
    const absl::Status s = (*group)->AllReduceSum(absl::MakeSpan(values));
    if (!s.ok()) {
      state.SkipWithError(s.ToString().c_str());
      break;
    }
  }
  const double bytes = values.size() * sizeof(float);
  // Per rank (the threads' mean, not their sum).
  state.counters["payload_MB"] =
      benchmark::Counter(bytes / 1e6, benchmark::Counter::kAvgThreads);
  // What a ring all-reduce sends (and receives) per rank.
  state.counters["ring_MB"] =
      benchmark::Counter(2.0 * (o.world_size - 1) / o.world_size * bytes / 1e6,
                         benchmark::Counter::kAvgThreads);
}
BENCHMARK(BM_AllReduceSum)
    ->Arg(16384)
    ->Arg(879000)
    ->Threads(2)
    ->Threads(4)
    ->Iterations(100)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace mdf::train

BENCHMARK_MAIN();
