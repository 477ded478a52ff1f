// Data-parallel plumbing of the trainer: where the ranks meet, which share
// of the training items and which random stream each rank gets, and the
// collectives of one step. The process group is libtorch's
// c10d::ProcessGroupGloo over a c10d::TCPStore rendezvous (PyTorch's own
// distributed runtime, no protocol of our own); this header does not include
// torch, and no libtorch or Gloo exception leaves distributed.cc: every
// error is an absl::Status.
//
// Launch, as PyTorch users know it: every rank gets MASTER_ADDR,
// MASTER_PORT, WORLD_SIZE and RANK (or the mdf_train flags of the same
// meaning, which win). Rank 0 hosts the store on MASTER_PORT; all ranks
// connect to MASTER_ADDR:MASTER_PORT, publish their Gloo address there and
// connect a full mesh. WORLD_SIZE 1 (or unset) creates no group at all.
#ifndef MDF_MODEL_TRAIN_DISTRIBUTED_H_
#define MDF_MODEL_TRAIN_DISTRIBUTED_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "absl/types/span.h"

namespace mdf::train {

// One rank's view of the group it belongs to.
struct DistOptions {
  int world_size = 1;  // Ranks; 1 = one process, no process group.
  int rank = 0;        // In [0, world_size); rank 0 hosts the store.
  std::string master_addr = "127.0.0.1";  // Host of rank 0's store.
  int master_port = 29500;                // Port of rank 0's store.
  // Bound on the rendezvous (every rank joined) and on each collective (a
  // rank that died or stalls): past it the others fail instead of hanging.
  absl::Duration timeout = absl::Seconds(300);
  // Network interface Gloo binds (PyTorch's GLOO_SOCKET_IFNAME, e.g. eth0,
  // lo); empty = Gloo's default, the address the host name resolves to, or
  // loopback when it resolves to none of this host's.
  std::string interface;
};

// What the command line says; unset members come from the environment
// (MASTER_ADDR, MASTER_PORT, WORLD_SIZE, RANK, GLOO_SOCKET_IFNAME), then
// DistOptions' defaults.
struct DistOverrides {
  std::optional<int> world_size;
  std::optional<int> rank;
  std::optional<std::string> master_addr;
  std::optional<int> master_port;
  std::optional<absl::Duration> timeout;
};

// Looks up an environment variable; nullopt when unset.
using EnvLookup =
    std::function<std::optional<std::string>(const std::string& name)>;

// The process environment (getenv).
std::optional<std::string> ProcessEnv(const std::string& name);

// Flags over environment over defaults. INVALID_ARGUMENT naming the variable
// or flag for a non-integer, world_size < 1, rank outside [0, world_size),
// a port outside [1, 65535], an empty address or a timeout <= 0 when
// world_size > 1.
absl::StatusOr<DistOptions> ResolveDistOptions(
    const DistOverrides& overrides, const EnvLookup& env = ProcessEnv);

// Seed of the batch stream of `rank` for a run started (or resumed) at
// `start_step`. Rank 0's is the single-process seed, seed * 7919 +
// start_step, so rank 0 of one draws what a run always drew; the other
// ranks' are SplitMix64 mixes of it and the rank, distinct per rank.
uint64_t RankStreamSeed(uint64_t seed, int start_step, int rank);

// The items (training windows or clouds, 0..num_items-1) of shard `shard`
// out of `num_shards`: those with index ≡ shard (mod num_shards),
// ascending. Every item is in exactly one shard; sizes differ by at most 1;
// interleaved rather than contiguous so every shard spans every episode.
// FAILED_PRECONDITION when a shard would be empty (num_items < num_shards).
absl::StatusOr<std::vector<int64_t>> ShardItems(int64_t num_items,
                                                int num_shards, int shard);

// Time and payload of the collectives so far.
struct CommStats {
  int64_t calls = 0;
  // Payload bytes this rank contributed (sum of buffer sizes). A ring
  // all-reduce sends and receives 2 (W - 1) / W times its payload.
  int64_t bytes = 0;
  // Wall time inside collectives, including the wait for slower ranks.
  double seconds = 0.0;
};

// One rank's membership of a Gloo process group.
//
// Owns the TCPStore client (and, on rank 0, the store's server) and the Gloo
// group; the destructor closes their sockets, which makes a peer still in a
// collective fail at once rather than at its timeout.
//
// Thread-safety: none; one thread makes every call. Every rank must make the
// same calls in the same order with the same sizes (data parallelism's
// contract); the trainer checks its ranks agree on sizes before the first
// step, since a mismatch is otherwise an error only where Gloo notices it.
//
// Failure: a collective that fails (a peer died: UNAVAILABLE; a peer did not
// arrive within the timeout: DEADLINE_EXCEEDED; anything else: INTERNAL)
// leaves the group broken; later calls return FAILED_PRECONDITION with the
// first error. Errors name the operation, this rank and the world size.
class ProcessGroup {
 public:
  // Rendezvous with the other world_size - 1 ranks; blocks until all of
  // them joined or options.timeout passed. Errors: INVALID_ARGUMENT for
  // world_size < 2 or a bad rank; DEADLINE_EXCEEDED when a rank did not
  // join in time (rank 0 says how many did) or rank 0's store was not
  // reachable in time; UNAVAILABLE when rank 0 cannot listen on the port
  // (e.g. it is in use).
  static absl::StatusOr<std::unique_ptr<ProcessGroup>> Connect(
      const DistOptions& options);
  ~ProcessGroup();
  ProcessGroup(const ProcessGroup&) = delete;
  ProcessGroup& operator=(const ProcessGroup&) = delete;

  int rank() const;
  int world_size() const;

  // Element-wise sum over the ranks, in place.
  absl::Status AllReduceSum(absl::Span<float> values);
  // `root`'s values into every rank's `values` (same size on every rank).
  absl::Status Broadcast(absl::Span<float> values, int root);
  // Every rank's `values` (same size n on every rank), rank-major:
  // world_size * n values, rank r's at [r * n, (r + 1) * n).
  absl::StatusOr<std::vector<double>> AllGather(
      absl::Span<const double> values);

  CommStats stats() const;

 private:
  struct Impl;
  explicit ProcessGroup(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace mdf::train

#endif  // MDF_MODEL_TRAIN_DISTRIBUTED_H_
