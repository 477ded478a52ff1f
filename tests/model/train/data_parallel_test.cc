// Data-parallel training with the real `mdf_train` binary, one process per
// rank, meeting on a TCPStore on 127.0.0.1: two ranks end with the weights
// one process gets on the union of their batches (the doubled batch), a
// resumed run continues from the shared checkpoint, ranks that disagree on
// it or on the optimizer's flags are refused, and a rank that dies or never
// joins makes the other fail with a clear error in time instead of hanging.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <torch/torch.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/train/synth.h"
#include "model/train/trainer.h"
#include "tests/model/train/loopback_port.h"

extern char** environ;

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::mdf::train::testing::FreeLoopbackPort;
using ::testing::AllOf;
using ::testing::HasSubstr;

const std::string& Binary() {
  static const std::string path =
      std::string(MDF_BINARY_DIR) + "/model/train/mdf_train";
  return path;
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// One mdf_train process, its stderr in `log`.
struct Rank {
  pid_t pid = -1;
  std::string log;
};

Rank Spawn(const std::vector<std::string>& args,
           const std::map<std::string, std::string>& env,
           const std::string& log) {
  std::vector<std::string> argv_s = {Binary()};
  argv_s.insert(argv_s.end(), args.begin(), args.end());
  std::vector<std::string> env_s;
  for (char** e = environ; *e != nullptr; ++e) {
    const std::string kv(*e);
    const std::string name = kv.substr(0, kv.find('='));
    if (!env.contains(name)) env_s.push_back(kv);
  }
  for (const auto& [k, v] : env) env_s.push_back(k + "=" + v);
  std::vector<char*> argv, envp;
  for (auto& a : argv_s) argv.push_back(a.data());
  argv.push_back(nullptr);
  for (auto& e : env_s) envp.push_back(e.data());
  envp.push_back(nullptr);
  Rank r;
  r.log = log;
  r.pid = fork();
  if (r.pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      dup2(fd, STDOUT_FILENO);
      dup2(fd, STDERR_FILENO);
    }
    execve(argv[0], argv.data(), envp.data());
    _exit(127);
  }
  return r;
}

// The exit code, or -1 after killing a process still running at `timeout`.
int Wait(const Rank& r, std::chrono::seconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  int status = 0;
  while (std::chrono::steady_clock::now() < deadline) {
    const pid_t done = waitpid(r.pid, &status, WNOHANG);
    if (done == r.pid) return WIFEXITED(status) ? WEXITSTATUS(status) : -2;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  kill(r.pid, SIGKILL);
  waitpid(r.pid, &status, 0);
  return -1;
}

std::vector<torch::Tensor> CheckpointParams(const std::string& ckpt) {
  torch::serialize::InputArchive in;
  in.load_from(ckpt);
  std::vector<torch::Tensor> params;
  for (int i = 0;; ++i) {
    torch::Tensor p;
    if (!in.try_read(absl::StrCat("param/", i), p)) break;
    params.push_back(p);
  }
  return params;
}

// The test MDF's width: its attention layers' in_proj_bias is [3 * 16].
constexpr int64_t kDModel = 16;

// Largest element-wise difference of two parameter lists (inf if their
// shapes differ), naming where it is in `where`. The key third of an
// attention in_proj_bias is left out: a bias shared by every key shifts
// every logit of a query alike, which softmax ignores, so its gradient is
// zero but for round-off, and Adam (which divides by the gradient's RMS)
// turns that round-off into steps of the order of the learning rate that
// differ with the summation order. It changes no output.
double MaxDiff(const std::vector<torch::Tensor>& a,
               const std::vector<torch::Tensor>& b,
               std::string* where = nullptr) {
  if (a.size() != b.size() || a.empty()) return INFINITY;
  double m = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (!a[i].sizes().equals(b[i].sizes())) return INFINITY;
    torch::Tensor d = (a[i] - b[i]).abs();
    if (d.dim() == 1 && d.size(0) == 3 * kDModel) {
      d.narrow(0, kDModel, kDModel).zero_();
    }
    const double di = d.max().item<double>();
    if (di > m && where != nullptr) {
      *where = absl::StrCat("param/", i, " of shape [",
                            absl::StrJoin(a[i].sizes(), ","), "]");
    }
    m = std::max(m, di);
  }
  return m;
}

class DataParallelTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    SetTorchThreads(1);
    dir_ = ::testing::TempDir() + "/" + std::to_string(::getpid()) +
           "_data_parallel_test";
    std::filesystem::create_directories(dir_);
    SynthOptions so;  // 4 train episodes x 12 frames: 28 windows of 6.
    so.num_episodes = 6;
    so.episode_length = 12;
    so.num_points = 256;
    so.seed = 3;
    so.valid_fraction = 0.34;
    data_ = dir_ + "/data.h5";
    ASSERT_THAT(WriteSynthDataset(data_, so), IsOk());
  }

  // The logs are in the failures' messages; nothing else is worth keeping.
  static void TearDownTestSuite() {
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }

  static std::string Path(const std::string& name) { return dir_ + "/" + name; }

  // A small MDF without point clouds (no stage-1 file needed).
  static std::vector<std::string> MdfFlags(const std::string& out,
                                           int steps = 8, int batch = 4) {
    return {"mdf",
            "--data=" + data_,
            "--out=" + out,
            "--modalities=wrench,action,proprio,reward",
            "--d_model=16",
            "--num_layers=1",
            "--num_heads=2",
            "--d_ff=32",
            "--t_max=6",
            "--noise_embed_dim=8",
            "--noise_hidden_dim=4",
            "--nominal_windows=0",
            absl::StrCat("--steps=", steps),
            absl::StrCat("--batch_size=", batch),
            "--warmup_steps=2",
            "--eval_every=4",
            "--checkpoint_every=4",
            "--progress=false",
            "--threads=1",
            "--seed=5",
            "--log_level=info"};
  }

  static std::vector<std::string> AeFlags(const std::string& out) {
    return {"ae",
            "--data=" + data_,
            "--out=" + out,
            "--latent_dim=8",
            "--decoder_hidden_dim=16",
            "--decoder_time_dim=8",
            "--decoder_points=16",
            "--steps=6",
            "--batch_size=3",
            "--warmup_steps=2",
            "--checkpoint_every=6",
            "--progress=false",
            "--threads=1",
            "--seed=5"};
  }

  static std::map<std::string, std::string> RankEnv(int rank, int world,
                                                    int port) {
    return {{"WORLD_SIZE", std::to_string(world)},
            {"RANK", std::to_string(rank)},
            {"MASTER_ADDR", "127.0.0.1"},
            {"MASTER_PORT", std::to_string(port)},
            {"GLOO_SOCKET_IFNAME", "lo"}};
  }

  // Runs `flags` once per rank (world ranks, same flags) and returns every
  // rank's exit code; logs in <name>.rank<r>.log.
  static std::vector<int> RunRanks(const std::string& name, int world,
                                   const std::vector<std::string>& flags,
                                   std::vector<std::string> extra = {}) {
    const int port = FreeLoopbackPort();
    std::vector<Rank> ranks;
    for (int r = 0; r < world; ++r) {
      std::vector<std::string> args = flags;
      args.insert(args.end(), extra.begin(), extra.end());
      args.push_back("--dist_timeout_s=60");
      ranks.push_back(Spawn(args, RankEnv(r, world, port),
                            Path(absl::StrCat(name, ".rank", r, ".log"))));
    }
    std::vector<int> codes;
    for (const Rank& r : ranks) {
      codes.push_back(Wait(r, std::chrono::seconds(120)));
      if (codes.back() != 0) ADD_FAILURE() << r.log << ":\n" << ReadFile(r.log);
    }
    return codes;
  }

  // One process, no data-parallel environment.
  static int RunOne(const std::string& name,
                    const std::vector<std::string>& flags) {
    const Rank r = Spawn(flags, {}, Path(name + ".log"));
    const int code = Wait(r, std::chrono::seconds(120));
    if (code != 0) ADD_FAILURE() << r.log << ":\n" << ReadFile(r.log);
    return code;
  }

  static std::string dir_, data_;
};

std::string DataParallelTest::dir_, DataParallelTest::data_;

// Summation order differs (a backward pass per rank and an all-reduce
// against one backward pass on the union), nothing else: float round-off.
constexpr double kTolerance = 1e-6;

TEST_F(DataParallelTest, TwoRanksTrainTheMdfAsOneProcessOnTheUnionBatch) {
  const std::string dp = Path("mdf_dp.safetensors");
  const std::string one = Path("mdf_union.safetensors");
  const std::string half = Path("mdf_half.safetensors");
  EXPECT_THAT(RunRanks("mdf_dp", 2, MdfFlags(dp)), ::testing::Each(0));
  // The doubled batch: one process drawing both ranks' batches (their
  // shards, their streams) and stepping once on the 8 windows.
  ASSERT_EQ(RunOne("mdf_union",
                   [&] {
                     auto f = MdfFlags(one);
                     f.push_back("--emulate_ranks=2");
                     return f;
                   }()),
            0);
  ASSERT_EQ(RunOne("mdf_half", MdfFlags(half)), 0);

  const auto dp_params = CheckpointParams(dp + ".ckpt");
  const auto one_params = CheckpointParams(one + ".ckpt");
  ASSERT_FALSE(dp_params.empty());
  std::string where;
  EXPECT_LT(MaxDiff(dp_params, one_params, &where), kTolerance) << where;
  // The check can fail: rank 0's batches alone lead elsewhere.
  EXPECT_GT(MaxDiff(dp_params, CheckpointParams(half + ".ckpt")),
            1000 * kTolerance);
  // Rank 1 checked at the end that its weights are rank 0's (it exits 0
  // only then) and wrote nothing.
  EXPECT_THAT(ReadFile(Path("mdf_dp.rank1.log")), HasSubstr("rank 0 writes"));
  EXPECT_THAT(ReadFile(Path("mdf_dp.rank0.log")),
              AllOf(HasSubstr("rank 0 of 2: all-reduce"),
                    HasSubstr("MB/step payload")));
  EXPECT_TRUE(std::filesystem::exists(dp));
  EXPECT_FALSE(std::filesystem::exists(dp + ".ckpt.tmp"));
}

TEST_F(DataParallelTest, TwoRanksTrainTheAutoencoderAsOneProcessOnTheUnion) {
  const std::string dp = Path("ae_dp.safetensors");
  const std::string one = Path("ae_union.safetensors");
  EXPECT_THAT(RunRanks("ae_dp", 2, AeFlags(dp)), ::testing::Each(0));
  ASSERT_EQ(RunOne("ae_union",
                   [&] {
                     auto f = AeFlags(one);
                     f.push_back("--emulate_ranks=2");
                     return f;
                   }()),
            0);
  const auto dp_params = CheckpointParams(dp + ".ckpt");
  ASSERT_FALSE(dp_params.empty());
  std::string where;
  EXPECT_LT(MaxDiff(dp_params, CheckpointParams(one + ".ckpt"), &where),
            kTolerance)
      << where;
}

TEST_F(DataParallelTest, RanksResumeFromTheSharedCheckpoint) {
  const std::string dp = Path("resume_dp.safetensors");
  const std::string one = Path("resume_union.safetensors");
  // 4 steps, then every rank resumes from rank 0's checkpoint to 8.
  EXPECT_THAT(RunRanks("resume_dp_a", 2, MdfFlags(dp, /*steps=*/4)),
              ::testing::Each(0));
  EXPECT_THAT(
      RunRanks("resume_dp_b", 2, MdfFlags(dp, /*steps=*/8), {"--resume"}),
      ::testing::Each(0));
  EXPECT_THAT(ReadFile(Path("resume_dp_b.rank1.log")),
              HasSubstr("resumed from"));
  // The same interruption, emulated in one process.
  auto flags = MdfFlags(one, /*steps=*/4);
  flags.push_back("--emulate_ranks=2");
  ASSERT_EQ(RunOne("resume_union_a", flags), 0);
  flags = MdfFlags(one, /*steps=*/8);
  flags.push_back("--emulate_ranks=2");
  flags.push_back("--resume");
  ASSERT_EQ(RunOne("resume_union_b", flags), 0);
  std::string where;
  EXPECT_LT(MaxDiff(CheckpointParams(dp + ".ckpt"),
                    CheckpointParams(one + ".ckpt"), &where),
            kTolerance)
      << where;
}

TEST_F(DataParallelTest, RanksThatSeeDifferentCheckpointsAreRefused) {
  const std::string dp = Path("mismatch.safetensors");
  EXPECT_THAT(RunRanks("mismatch_a", 2, MdfFlags(dp, /*steps=*/4)),
              ::testing::Each(0));
  // Rank 1 is pointed at an output without a checkpoint: it would start
  // from step 0 while rank 0 resumes at 4.
  const int port = FreeLoopbackPort();
  auto flags = MdfFlags(dp, /*steps=*/8);
  flags.push_back("--resume");
  flags.push_back("--dist_timeout_s=60");
  auto other = MdfFlags(Path("elsewhere.safetensors"), /*steps=*/8);
  other.push_back("--resume");
  other.push_back("--dist_timeout_s=60");
  const Rank r0 = Spawn(flags, RankEnv(0, 2, port), Path("mismatch.rank0.log"));
  const Rank r1 = Spawn(other, RankEnv(1, 2, port), Path("mismatch.rank1.log"));
  EXPECT_EQ(Wait(r0, std::chrono::seconds(60)), 1);
  EXPECT_EQ(Wait(r1, std::chrono::seconds(60)), 1);
  EXPECT_THAT(ReadFile(r0.log),
              AllOf(HasSubstr("ranks disagree on the step to start from"),
                    HasSubstr("rank 0 has 4"), HasSubstr("rank 1 has 0")));
}

TEST_F(DataParallelTest, RanksWithDifferentOptimizerFlagsAreRefused) {
  const int port = FreeLoopbackPort();
  auto flags = MdfFlags(Path("lr.safetensors"));
  flags.push_back("--dist_timeout_s=60");
  auto other = flags;
  other.push_back("--lr=0.002");
  const Rank r0 = Spawn(flags, RankEnv(0, 2, port), Path("lr.rank0.log"));
  const Rank r1 = Spawn(other, RankEnv(1, 2, port), Path("lr.rank1.log"));
  EXPECT_EQ(Wait(r0, std::chrono::seconds(60)), 1);
  EXPECT_EQ(Wait(r1, std::chrono::seconds(60)), 1);
  EXPECT_THAT(ReadFile(r1.log), AllOf(HasSubstr("ranks disagree on --lr"),
                                      HasSubstr("rank 1 has 0.002")));
  EXPECT_FALSE(std::filesystem::exists(Path("lr.safetensors")));
}

TEST_F(DataParallelTest, ARankThatDiesFailsTheOtherWithAClearError) {
  const int port = FreeLoopbackPort();
  // Long enough that rank 1 is killed mid-training.
  auto flags = MdfFlags(Path("dies.safetensors"), /*steps=*/1000000);
  flags.push_back("--dist_timeout_s=60");
  flags.push_back("--checkpoint_every=0");
  const Rank r0 = Spawn(flags, RankEnv(0, 2, port), Path("dies.rank0.log"));
  const Rank r1 = Spawn(flags, RankEnv(1, 2, port), Path("dies.rank1.log"));
  // Until both train (or give up after 60 s).
  for (int i = 0; i < 600; ++i) {
    if (ReadFile(r1.log).find("every rank joined") != std::string::npos) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  std::this_thread::sleep_for(std::chrono::seconds(1));
  ASSERT_EQ(kill(r1.pid, SIGKILL), 0);
  const auto t0 = std::chrono::steady_clock::now();
  // Far sooner than the 60 s timeout: the dead rank's sockets close.
  EXPECT_EQ(Wait(r0, std::chrono::seconds(30)), 1) << ReadFile(r0.log);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(30));
  Wait(r1, std::chrono::seconds(5));
  EXPECT_THAT(ReadFile(r0.log),
              AllOf(HasSubstr("data-parallel all-reduce (rank 0 of 2) failed"),
                    HasSubstr("UNAVAILABLE")));
}

TEST_F(DataParallelTest, ARankThatNeverJoinsFailsTrainingAtTheTimeout) {
  MdfOptions o;
  o.data_path = data_;
  o.out_path = Path("alone.safetensors");
  o.modalities = {"wrench", "action", "proprio", "reward"};
  o.transformer.d_model = 16;
  o.transformer.num_layers = 1;
  o.transformer.num_heads = 2;
  o.transformer.d_ff = 32;
  o.transformer.t_max = 6;
  o.nominal_windows = 0;
  o.optim.steps = 4;
  o.optim.batch_size = 4;
  o.optim.progress = false;
  o.optim.dist.world_size = 2;
  o.optim.dist.rank = 0;
  o.optim.dist.master_port = FreeLoopbackPort();
  o.optim.dist.interface = "lo";
  o.optim.dist.timeout = absl::Seconds(3);
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_THAT(TrainMdf(o), StatusIs(absl::StatusCode::kDeadlineExceeded,
                                    AllOf(HasSubstr("rendezvous"),
                                          HasSubstr("1/2 ranks joined"))));
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(30));
  EXPECT_FALSE(std::filesystem::exists(o.out_path));
}

}  // namespace
}  // namespace mdf::train
