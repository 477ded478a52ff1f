// The data-parallel plumbing: launch settings from flags and environment,
// per-rank streams and shards, and a real two-rank Gloo group over a
// TCPStore on 127.0.0.1 (one thread per rank): its collectives, and a rank
// that never joins, dies or stalls making the other fail in time.
#include "model/train/distributed.h"

#include <chrono>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/model/train/loopback_port.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::mdf::train::testing::FreeLoopbackPort;
using ::testing::AllOf;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

EnvLookup FakeEnv(std::map<std::string, std::string> vars) {
  return [vars = std::move(vars)](
             const std::string& name) -> std::optional<std::string> {
    const auto it = vars.find(name);
    if (it == vars.end()) return std::nullopt;
    return it->second;
  };
}

TEST(ResolveDistOptionsTest, NoEnvironmentIsOneProcess) {
  auto o = ResolveDistOptions({}, FakeEnv({}));
  ASSERT_THAT(o, IsOk());
  EXPECT_EQ(o->world_size, 1);
  EXPECT_EQ(o->rank, 0);
}

TEST(ResolveDistOptionsTest, ReadsPyTorchsVariables) {
  auto o =
      ResolveDistOptions({}, FakeEnv({{"WORLD_SIZE", "4"},
                                      {"RANK", "3"},
                                      {"MASTER_ADDR", "mdf-train-0.mdf-train"},
                                      {"MASTER_PORT", "29400"},
                                      {"GLOO_SOCKET_IFNAME", "eth0"}}));
  ASSERT_THAT(o, IsOk());
  EXPECT_EQ(o->world_size, 4);
  EXPECT_EQ(o->rank, 3);
  EXPECT_EQ(o->master_addr, "mdf-train-0.mdf-train");
  EXPECT_EQ(o->master_port, 29400);
  EXPECT_EQ(o->interface, "eth0");
}

TEST(ResolveDistOptionsTest, FlagsWinOverTheEnvironment) {
  DistOverrides flags;
  flags.rank = 1;
  flags.master_port = 12345;
  flags.timeout = absl::Seconds(7);
  auto o = ResolveDistOptions(
      flags,
      FakeEnv({{"WORLD_SIZE", "2"}, {"RANK", "0"}, {"MASTER_PORT", "29400"}}));
  ASSERT_THAT(o, IsOk());
  EXPECT_EQ(o->world_size, 2);
  EXPECT_EQ(o->rank, 1);
  EXPECT_EQ(o->master_port, 12345);
  EXPECT_EQ(o->timeout, absl::Seconds(7));
}

TEST(ResolveDistOptionsTest, BadSettingsNameTheVariable) {
  EXPECT_THAT(ResolveDistOptions({}, FakeEnv({{"WORLD_SIZE", "two"}})),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("WORLD_SIZE='two'")));
  EXPECT_THAT(
      ResolveDistOptions({}, FakeEnv({{"WORLD_SIZE", "2"}, {"RANK", "2"}})),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("RANK")));
  EXPECT_THAT(
      ResolveDistOptions(
          {}, FakeEnv({{"WORLD_SIZE", "2"}, {"MASTER_PORT", "70000"}})),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("MASTER_PORT")));
  DistOverrides flags;
  flags.world_size = 0;
  EXPECT_THAT(
      ResolveDistOptions(flags, FakeEnv({})),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("world size")));
}

TEST(RankStreamSeedTest, RankZeroKeepsTheSingleProcessSeedOthersDiffer) {
  EXPECT_EQ(RankStreamSeed(3, 0, 0), 3u * 7919);
  EXPECT_EQ(RankStreamSeed(3, 500, 0), 3u * 7919 + 500);
  std::set<uint64_t> seeds;
  for (int r = 0; r < 64; ++r) seeds.insert(RankStreamSeed(3, 500, r));
  EXPECT_EQ(seeds.size(), 64u);
  EXPECT_EQ(RankStreamSeed(3, 500, 5), RankStreamSeed(3, 500, 5));
  EXPECT_NE(RankStreamSeed(3, 500, 5), RankStreamSeed(4, 500, 5));
}

TEST(ShardItemsTest, ShardsPartitionTheItems) {
  std::vector<int> seen(11, 0);
  for (int s = 0; s < 3; ++s) {
    auto items = ShardItems(11, 3, s);
    ASSERT_THAT(items, IsOk());
    EXPECT_GE(items->size(), 3u);
    EXPECT_LE(items->size(), 4u);
    for (int64_t i : *items) ++seen[i];
  }
  EXPECT_THAT(seen, ::testing::Each(1));
  EXPECT_THAT(*ShardItems(5, 1, 0), ElementsAre(0, 1, 2, 3, 4));
  EXPECT_THAT(*ShardItems(5, 2, 1), ElementsAre(1, 3));
  EXPECT_THAT(ShardItems(2, 3, 0),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("fewer ranks")));
}

DistOptions Loopback(int rank, int world_size, int port, absl::Duration t) {
  DistOptions o;
  o.world_size = world_size;
  o.rank = rank;
  o.master_addr = "127.0.0.1";
  o.master_port = port;
  o.timeout = t;
  o.interface = "lo";
  return o;
}

// Connects ranks 0..world_size-1 of one group, one thread each.
std::vector<std::unique_ptr<ProcessGroup>> ConnectAll(int world_size,
                                                      absl::Duration timeout) {
  const int port = FreeLoopbackPort();
  std::vector<absl::StatusOr<std::unique_ptr<ProcessGroup>>> groups(world_size);
  std::vector<std::thread> threads;
  for (int r = 0; r < world_size; ++r) {
    threads.emplace_back([&, r] {
      groups[r] = ProcessGroup::Connect(Loopback(r, world_size, port, timeout));
    });
  }
  for (auto& t : threads) t.join();
  std::vector<std::unique_ptr<ProcessGroup>> out;
  for (auto& g : groups) {
    EXPECT_THAT(g, IsOk());
    if (g.ok()) out.push_back(std::move(*g));
  }
  return out;
}

TEST(ProcessGroupTest, TwoRanksSumBroadcastAndGather) {
  auto groups = ConnectAll(2, absl::Seconds(30));
  ASSERT_EQ(groups.size(), 2u);
  std::vector<std::vector<float>> values = {{1, 2, 3}, {10, 20, 30}};
  std::vector<std::vector<float>> roots = {{0, 0}, {7, 8}};
  std::vector<std::vector<double>> gathered(2);
  std::vector<absl::Status> status(3 * 2);
  std::vector<std::thread> threads;
  for (int r = 0; r < 2; ++r) {
    threads.emplace_back([&, r] {
      status[3 * r] = groups[r]->AllReduceSum(absl::MakeSpan(values[r]));
      status[3 * r + 1] = groups[r]->Broadcast(absl::MakeSpan(roots[r]), 1);
      const double mine[] = {double(r), 100.0 + r};
      auto g = groups[r]->AllGather(mine);
      status[3 * r + 2] = g.status();
      if (g.ok()) gathered[r] = *g;
    });
  }
  for (auto& t : threads) t.join();
  for (const auto& s : status) EXPECT_THAT(s, IsOk());
  for (int r = 0; r < 2; ++r) {
    EXPECT_THAT(values[r], ElementsAre(11, 22, 33));
    EXPECT_THAT(roots[r], ElementsAre(7, 8));
    EXPECT_THAT(gathered[r], ElementsAre(0, 100, 1, 101));
    const CommStats stats = groups[r]->stats();
    EXPECT_EQ(stats.calls, 3);
    EXPECT_EQ(stats.bytes, 3 * 4 + 2 * 4 + 2 * 8);
    EXPECT_GT(stats.seconds, 0.0);
  }
}

double SecondsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
      .count();
}

TEST(ProcessGroupTest, ARankThatNeverJoinsFailsTheRendezvousInTime) {
  const auto t0 = std::chrono::steady_clock::now();
  auto group = ProcessGroup::Connect(
      Loopback(0, 2, FreeLoopbackPort(), absl::Seconds(2)));
  EXPECT_THAT(group,
              StatusIs(absl::StatusCode::kDeadlineExceeded,
                       AllOf(HasSubstr("rendezvous"), HasSubstr("rank 0 of 2"),
                             HasSubstr("1/2 ranks joined"))));
  EXPECT_LT(SecondsSince(t0), 15.0);
}

TEST(ProcessGroupTest, NoRankZeroFailsTheOthersInTime) {
  const auto t0 = std::chrono::steady_clock::now();
  auto group = ProcessGroup::Connect(
      Loopback(1, 2, FreeLoopbackPort(), absl::Seconds(2)));
  EXPECT_THAT(group, StatusIs(absl::StatusCode::kDeadlineExceeded,
                              AllOf(HasSubstr("rendezvous"),
                                    HasSubstr("is rank 0 running"))));
  EXPECT_LT(SecondsSince(t0), 15.0);
}

TEST(ProcessGroupTest, APortInUseIsUnavailable) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_ANY);
  addr.sin_port = 0;
  socklen_t len = sizeof(addr);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
  ASSERT_EQ(::listen(fd, 1), 0);
  ASSERT_EQ(::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len), 0);
  auto group = ProcessGroup::Connect(
      Loopback(0, 2, ntohs(addr.sin_port), absl::Seconds(2)));
  ::close(fd);
  EXPECT_THAT(group,
              StatusIs(absl::StatusCode::kUnavailable,
                       AllOf(HasSubstr("rendezvous"), HasSubstr("store"))));
}

TEST(ProcessGroupTest, ARankThatLeavesFailsTheOthersCollective) {
  auto groups = ConnectAll(2, absl::Seconds(20));
  ASSERT_EQ(groups.size(), 2u);
  groups[1].reset();  // Rank 1 goes away: its sockets close.
  std::vector<float> v(1000, 1.0f);
  const auto t0 = std::chrono::steady_clock::now();
  const absl::Status s = groups[0]->AllReduceSum(absl::MakeSpan(v));
  EXPECT_THAT(
      s, StatusIs(absl::StatusCode::kUnavailable,
                  AllOf(HasSubstr("all-reduce"), HasSubstr("rank 0 of 2"))));
  // Well before the 20 s timeout: the closed socket is noticed at once.
  EXPECT_LT(SecondsSince(t0), 10.0);
  // The group stays failed.
  EXPECT_THAT(groups[0]->AllReduceSum(absl::MakeSpan(v)),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("failed earlier")));
}

TEST(ProcessGroupTest, ARankThatStallsFailsTheOthersAtTheTimeout) {
  auto groups = ConnectAll(2, absl::Seconds(2));
  ASSERT_EQ(groups.size(), 2u);
  std::vector<float> v(10, 1.0f);
  const auto t0 = std::chrono::steady_clock::now();
  // Rank 1 is alive but never calls.
  EXPECT_THAT(
      groups[0]->AllReduceSum(absl::MakeSpan(v)),
      StatusIs(absl::StatusCode::kDeadlineExceeded, HasSubstr("all-reduce")));
  const double waited = SecondsSince(t0);
  EXPECT_GE(waited, 1.5);
  EXPECT_LT(waited, 15.0);
}

}  // namespace
}  // namespace mdf::train
