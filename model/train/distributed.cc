// The process group of distributed.h on libtorch's c10d: TCPStore for the
// rendezvous, ProcessGroupGloo for the collectives. Every libtorch / Gloo
// call runs inside a try block; exceptions become absl::Status here.
#include "model/train/distributed.h"

#include <ATen/ATen.h>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>
#include <cstdlib>
#include <exception>
#include <thread>
#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"

namespace mdf::train {
namespace {

// The exception's message without libtorch's backtrace, first line only
// (c10::Error appends a multi-line C++ trace).
std::string ExceptionMessage(const std::exception& e) {
  absl::string_view what;
  if (const auto* c10 = dynamic_cast<const c10::Error*>(&e)) {
    what = c10->what_without_backtrace();
  } else {
    what = e.what();
  }
  return std::string(what.substr(0, what.find('\n')));
}

// Gloo and the store say "timed out" / "Timed out" when a peer did not
// arrive in time; everything about sockets closing is a peer that died.
absl::StatusCode CodeOf(absl::string_view message) {
  const std::string m = absl::AsciiStrToLower(message);
  for (const char* timeout : {"timed out", "timeout"}) {
    if (absl::StrContains(m, timeout)) {
      return absl::StatusCode::kDeadlineExceeded;
    }
  }
  for (const char* closed :
       {"connection", "socket", "broken pipe", "address already in use"}) {
    if (absl::StrContains(m, closed)) return absl::StatusCode::kUnavailable;
  }
  return absl::StatusCode::kInternal;
}

absl::StatusOr<int> EnvInt(const EnvLookup& env, const char* name) {
  const std::optional<std::string> v = env(name);
  int parsed = 0;
  if (!absl::SimpleAtoi(*v, &parsed)) {
    return absl::InvalidArgumentError(
        absl::StrCat("environment ", name, "='", *v, "' is not an integer"));
  }
  return parsed;
}

uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

}  // namespace

std::optional<std::string> ProcessEnv(const std::string& name) {
  const char* v = std::getenv(name.c_str());
  if (v == nullptr) return std::nullopt;
  return std::string(v);
}

absl::StatusOr<DistOptions> ResolveDistOptions(const DistOverrides& overrides,
                                               const EnvLookup& env) {
  DistOptions o;
  if (overrides.world_size) {
    o.world_size = *overrides.world_size;
  } else if (env("WORLD_SIZE")) {
    absl::StatusOr<int> v = EnvInt(env, "WORLD_SIZE");
    if (!v.ok()) return v.status();
    o.world_size = *v;
  }
  if (overrides.rank) {
    o.rank = *overrides.rank;
  } else if (env("RANK")) {
    absl::StatusOr<int> v = EnvInt(env, "RANK");
    if (!v.ok()) return v.status();
    o.rank = *v;
  }
  if (overrides.master_addr) {
    o.master_addr = *overrides.master_addr;
  } else if (std::optional<std::string> v = env("MASTER_ADDR")) {
    o.master_addr = *v;
  }
  if (overrides.master_port) {
    o.master_port = *overrides.master_port;
  } else if (env("MASTER_PORT")) {
    absl::StatusOr<int> v = EnvInt(env, "MASTER_PORT");
    if (!v.ok()) return v.status();
    o.master_port = *v;
  }
  if (overrides.timeout) o.timeout = *overrides.timeout;
  if (std::optional<std::string> v = env("GLOO_SOCKET_IFNAME")) {
    o.interface = *v;
  }

  if (o.world_size < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "world size (--world_size / WORLD_SIZE) must be >= 1, got ",
        o.world_size));
  }
  if (o.rank < 0 || o.rank >= o.world_size) {
    return absl::InvalidArgumentError(
        absl::StrCat("rank (--rank / RANK) must be in [0, ", o.world_size,
                     "), got ", o.rank));
  }
  if (o.world_size == 1) return o;
  if (o.master_port < 1 || o.master_port > 65535) {
    return absl::InvalidArgumentError(
        absl::StrCat("master port (--master_port / MASTER_PORT) must be in "
                     "[1, 65535], got ",
                     o.master_port));
  }
  if (o.master_addr.empty()) {
    return absl::InvalidArgumentError(
        "master address (--master_addr / MASTER_ADDR) is empty");
  }
  if (o.timeout <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--dist_timeout_s must be > 0, got ",
                     absl::ToDoubleSeconds(o.timeout)));
  }
  return o;
}

uint64_t RankStreamSeed(uint64_t seed, int start_step, int rank) {
  const uint64_t base = seed * 7919 + static_cast<uint64_t>(start_step);
  if (rank == 0) return base;
  return SplitMix64(base ^ SplitMix64(static_cast<uint64_t>(rank)));
}

absl::StatusOr<std::vector<int64_t>> ShardItems(int64_t num_items,
                                                int num_shards, int shard) {
  if (num_shards < 1 || shard < 0 || shard >= num_shards) {
    return absl::InvalidArgumentError(
        absl::StrCat("shard ", shard, " of ", num_shards));
  }
  if (num_items < num_shards) {
    return absl::FailedPreconditionError(absl::StrCat(
        num_items, " training items cannot be split into ", num_shards,
        " non-empty shards: use fewer ranks or more data"));
  }
  std::vector<int64_t> items;
  items.reserve(num_items / num_shards + 1);
  for (int64_t i = shard; i < num_items; i += num_shards) items.push_back(i);
  return items;
}

// The store key every rank increments once connected.
constexpr char kJoinedKey[] = "mdf_train/joined";

struct ProcessGroup::Impl {
  DistOptions options;
  c10::intrusive_ptr<c10d::TCPStore> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
  CommStats stats;
  absl::Status broken;  // The first failure; OK while the group works.

  std::string Where(absl::string_view op) const {
    return absl::StrCat("data-parallel ", op, " (rank ", options.rank, " of ",
                        options.world_size, ")");
  }

  // Runs one collective: checks the group, times it, turns exceptions into
  // a status and remembers the first failure.
  absl::Status Run(absl::string_view op, int64_t bytes,
                   const std::function<void()>& body) {
    if (!broken.ok()) {
      return absl::FailedPreconditionError(absl::StrCat(
          Where(op), ": the group failed earlier: ", broken.message()));
    }
    const auto t0 = std::chrono::steady_clock::now();
    try {
      body();
    } catch (const std::exception& e) {
      const std::string message = ExceptionMessage(e);
      broken = absl::Status(
          CodeOf(message),
          absl::StrCat(Where(op), " failed: ", message,
                       " (a rank died, stalled or left; the timeout is ",
                       absl::FormatDuration(options.timeout), ")"));
      return broken;
    }
    stats.seconds +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
            .count();
    stats.calls += 1;
    stats.bytes += bytes;
    return absl::OkStatus();
  }

  void Wait(const c10::intrusive_ptr<c10d::Work>& work) const {
    work->wait(
        std::chrono::milliseconds(absl::ToInt64Milliseconds(options.timeout)));
  }
};

absl::StatusOr<std::unique_ptr<ProcessGroup>> ProcessGroup::Connect(
    const DistOptions& options) {
  if (options.world_size < 2 || options.rank < 0 ||
      options.rank >= options.world_size) {
    return absl::InvalidArgumentError(
        absl::StrCat("a process group needs world_size >= 2 and rank in [0, "
                     "world_size), got rank ",
                     options.rank, " of ", options.world_size));
  }
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  const std::chrono::milliseconds timeout(
      absl::ToInt64Milliseconds(options.timeout));
  const std::string at =
      absl::StrCat(options.master_addr, ":", options.master_port);
  const char* phase = "store";  // What the error below was about.
  try {
    c10d::TCPStoreOptions store_options;
    store_options.port = static_cast<std::uint16_t>(options.master_port);
    store_options.isServer = options.rank == 0;
    store_options.numWorkers = options.world_size;
    // Joining is counted below, so that a missing rank is named as such.
    store_options.waitWorkers = false;
    store_options.timeout = timeout;
    impl->store =
        c10::make_intrusive<c10d::TCPStore>(options.master_addr, store_options);
    impl->store->add(kJoinedKey, 1);
    if (options.rank == 0) {
      const auto deadline = std::chrono::steady_clock::now() + timeout;
      int64_t joined = impl->store->add(kJoinedKey, 0);
      while (joined < options.world_size &&
             std::chrono::steady_clock::now() < deadline) {
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
        joined = impl->store->add(kJoinedKey, 0);
      }
      if (joined < options.world_size) {
        return absl::DeadlineExceededError(absl::StrCat(
            "data-parallel rendezvous at ", at, " (rank 0 of ",
            options.world_size, "): ", joined, "/", options.world_size,
            " ranks joined within ", absl::FormatDuration(options.timeout),
            " (did every rank start, with the same MASTER_ADDR, MASTER_PORT "
            "and WORLD_SIZE?)"));
      }
    }
    phase = "Gloo mesh";
    auto gloo_options = c10d::ProcessGroupGloo::Options::create(timeout);
    gloo_options->devices.push_back(
        options.interface.empty()
            ? c10d::ProcessGroupGloo::createDefaultDevice()
            : c10d::ProcessGroupGloo::createDeviceForInterface(
                  options.interface));
    impl->group = c10::make_intrusive<c10d::ProcessGroupGloo>(
        impl->store, options.rank, options.world_size, gloo_options);
  } catch (const std::exception& e) {
    const std::string message = ExceptionMessage(e);
    return absl::Status(
        CodeOf(message),
        absl::StrCat("data-parallel rendezvous at ", at, " (rank ",
                     options.rank, " of ", options.world_size, ", ", phase,
                     ") failed within ", absl::FormatDuration(options.timeout),
                     ": ", message,
                     options.rank == 0
                         ? " (did every rank start, with the same MASTER_ADDR, "
                           "MASTER_PORT and WORLD_SIZE?)"
                         : " (is rank 0 running and MASTER_ADDR:MASTER_PORT "
                           "reachable from here?)"));
  }
  return std::unique_ptr<ProcessGroup>(new ProcessGroup(std::move(impl)));
}

ProcessGroup::ProcessGroup(std::unique_ptr<Impl> impl)
    : impl_(std::move(impl)) {}

ProcessGroup::~ProcessGroup() {
  // Releasing the group joins Gloo's worker threads; an exception there
  // must not escape a destructor.
  try {
    impl_->group.reset();
    impl_->store.reset();
  } catch (...) {
  }
}

int ProcessGroup::rank() const { return impl_->options.rank; }
int ProcessGroup::world_size() const { return impl_->options.world_size; }
CommStats ProcessGroup::stats() const { return impl_->stats; }

absl::Status ProcessGroup::AllReduceSum(absl::Span<float> values) {
  return impl_->Run(
      "all-reduce", static_cast<int64_t>(values.size() * sizeof(float)), [&] {
        std::vector<at::Tensor> tensors = {at::from_blob(
            values.data(), {static_cast<int64_t>(values.size())}, at::kFloat)};
        impl_->Wait(impl_->group->allreduce(tensors));
      });
}

absl::Status ProcessGroup::Broadcast(absl::Span<float> values, int root) {
  if (root < 0 || root >= world_size()) {
    return absl::InvalidArgumentError(
        absl::StrCat("broadcast root ", root, " of ", world_size()));
  }
  return impl_->Run(
      "broadcast", static_cast<int64_t>(values.size() * sizeof(float)), [&] {
        std::vector<at::Tensor> tensors = {at::from_blob(
            values.data(), {static_cast<int64_t>(values.size())}, at::kFloat)};
        c10d::BroadcastOptions options;
        options.rootRank = root;
        impl_->Wait(impl_->group->broadcast(tensors, options));
      });
}

absl::StatusOr<std::vector<double>> ProcessGroup::AllGather(
    absl::Span<const double> values) {
  const int64_t n = static_cast<int64_t>(values.size());
  std::vector<double> gathered(n * world_size());
  absl::Status status =
      impl_->Run("all-gather", static_cast<int64_t>(n * sizeof(double)), [&] {
        std::vector<at::Tensor> input = {at::tensor(
            at::ArrayRef<double>(values.data(), values.size()), at::kDouble)};
        std::vector<std::vector<at::Tensor>> output(1);
        for (int r = 0; r < world_size(); ++r) {
          output[0].push_back(at::empty({n}, at::kDouble));
        }
        impl_->Wait(impl_->group->allgather(output, input));
        for (int r = 0; r < world_size(); ++r) {
          const double* d = output[0][r].data_ptr<double>();
          std::copy(d, d + n, gathered.begin() + r * n);
        }
      });
  if (!status.ok()) return status;
  return gathered;
}

}  // namespace mdf::train
