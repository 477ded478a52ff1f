// SIGTERM drain of the real mdf_server binary, run as a subprocess: in-flight
// calls finish OK, an open StreamControl stream gets the chunk it has in
// progress and then ends UNAVAILABLE, new calls and frames are refused, the
// process exits 0 in time; a signal during start-up (model loading) ends the
// process at once.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "client/mdf_client.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/test_model.h"

namespace mdf::serving {
namespace {

using ::testing::HasSubstr;

// Starts mdf_server; returns its pid and gRPC port (0 on failure).
struct Child {
  pid_t pid = -1;
  int port = 0;
  FILE* log = nullptr;
};

// The servers' drain deadline unless a test sets its own: generous, so that
// in-flight work finishes under sanitizers on a loaded machine (ASan makes
// the slow model's calls several times slower).
constexpr int kDrainDeadlineS = 60;

// Starts mdf_server (with `extra_flags`) and reads its log up to the first
// line holding `until` ("listening grpc_port=" also parses the port).
Child StartServer(const std::string& repository,
                  const std::string& until = "listening grpc_port=",
                  const std::vector<std::string>& extra_flags = {}) {
  const std::string binary = std::string(MDF_BINARY_DIR) + "/server/mdf_server";
  std::vector<std::string> args = {
      binary, "--grpc_address=127.0.0.1:0",
      "--metrics_address=", "--model_repository=" + repository,
      absl::StrCat("--drain_deadline_s=", kDrainDeadlineS)};
  args.insert(args.end(), extra_flags.begin(), extra_flags.end());
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  int pipe_fds[2];
  EXPECT_EQ(pipe(pipe_fds), 0);
  Child child;
  child.pid = fork();
  if (child.pid == 0) {
    dup2(pipe_fds[1], STDERR_FILENO);
    close(pipe_fds[0]);
    execv(binary.c_str(), argv.data());
    _exit(127);
  }
  close(pipe_fds[1]);
  child.log = fdopen(pipe_fds[0], "r");
  char line[4096];
  while (fgets(line, sizeof(line), child.log) != nullptr) {
    const std::string text(line);
    const size_t at = text.find(until);
    if (at == std::string::npos) continue;
    if (until != "listening grpc_port=") break;
    const std::string rest = text.substr(at + 20);
    EXPECT_TRUE(absl::SimpleAtoi(rest.substr(0, rest.find(' ')), &child.port));
    break;
  }
  return child;
}

TEST(SigtermDrainTest, InFlightCallsFinishAndTheServerExitsZero) {
  testing::TempDir repo;
  testing::WriteTestModel(repo.path(), "slow", 1, 5, testing::SlowTestConfig());
  Child child = StartServer(repo.path());
  ASSERT_GT(child.port, 0) << "mdf_server did not start";
  // Keep draining the child's log so it never blocks on a full pipe.
  std::thread log_reader([log = child.log] {
    char line[4096];
    while (fgets(line, sizeof(line), log) != nullptr) {
    }
  });

  client::ClientOptions options;
  options.target = absl::StrCat("127.0.0.1:", child.port);
  options.timeout = absl::Seconds(30);
  options.max_attempts = 1;
  auto client = client::MdfClient::Connect(options);
  ASSERT_TRUE(client.ok());
  auto info = (*client)->GetModelInfo();
  ASSERT_TRUE(info.ok()) << info.status();

  mdf::v1::SampleActionsRequest slow;
  for (int t = 0; t < 3; ++t) *slow.add_history() = testing::TestFrame(t);
  slow.set_horizon(3);
  slow.mutable_sampling()->set_steps(1000);
  constexpr int kCalls = 4;
  std::vector<absl::Status> results(kCalls);
  std::vector<absl::Time> finished(kCalls);
  std::vector<std::thread> calls;
  for (int i = 0; i < kCalls; ++i) {
    calls.emplace_back([&, i] {
      results[i] = (*client)->SampleActions(slow).status();
      finished[i] = absl::Now();
    });
  }
  absl::SleepFor(absl::Milliseconds(100));  // All four are running.
  ASSERT_EQ(kill(child.pid, SIGTERM), 0);
  const absl::Time term = absl::Now();
  absl::SleepFor(absl::Milliseconds(200));  // main() polls every 50 ms.
  mdf::v1::SampleActionsRequest fast = slow;
  fast.mutable_sampling()->set_steps(2);
  const absl::Status refused = (*client)->SampleActions(fast).status();
  EXPECT_EQ(refused.code(), absl::StatusCode::kUnavailable) << refused;
  for (auto& t : calls) t.join();
  for (int i = 0; i < kCalls; ++i) {
    EXPECT_TRUE(results[i].ok()) << results[i];
    EXPECT_GT(finished[i], term) << "call " << i << " ended before SIGTERM";
  }

  int status = 0;
  ASSERT_EQ(waitpid(child.pid, &status, 0), child.pid);
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
  EXPECT_LT(absl::Now() - term, absl::Seconds(kDrainDeadlineS));
  log_reader.join();
  fclose(child.log);
}

// Reads the child's log until it closes, so the child never blocks on a
// full pipe, and keeps it for the test to read.
class LogReader {
 public:
  explicit LogReader(FILE* log)
      : thread_([this, log] {
          char line[4096];
          while (fgets(line, sizeof(line), log) != nullptr) text_ += line;
        }) {}
  ~LogReader() {
    if (thread_.joinable()) thread_.join();
  }
  // Waits for the child to close its log; returns all of it.
  const std::string& Join() {
    thread_.join();
    return text_;
  }

 private:
  std::string text_;  // Written by thread_ until it is joined.
  std::thread thread_;
};

// A client of the child on loopback, one attempt per call (no retries that
// would hide the drain's answers).
std::unique_ptr<client::MdfClient> ConnectTo(const Child& child) {
  client::ClientOptions options;
  options.target = absl::StrCat("127.0.0.1:", child.port);
  options.timeout = absl::Seconds(30);
  options.max_attempts = 1;
  auto client = client::MdfClient::Connect(options);
  EXPECT_TRUE(client.ok()) << client.status();
  return client.ok() ? *std::move(client) : nullptr;
}

// Session options of the slow model (h = 2, H = 2) whose chunks take about
// `steps` ms on the engine.
mdf::v1::SessionOptions SlowSession(int steps, int num_samples = 1) {
  mdf::v1::SessionOptions open;
  open.set_history(2);
  open.set_horizon(2);
  open.mutable_sampling()->set_steps(steps);
  open.mutable_sampling()->set_num_samples(num_samples);
  open.mutable_sampling()->set_seed(1);
  open.set_robot_id("drain-test");
  return open;
}

// Waits for the child to exit; returns its exit code (-1 if signalled).
int WaitForExit(const Child& child) {
  int status = 0;
  EXPECT_EQ(waitpid(child.pid, &status, 0), child.pid);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(SigtermDrainTest, OpenStreamGetsItsChunkInProgressThenEndsUnavailable) {
  testing::TempDir repo;
  testing::WriteTestModel(repo.path(), "slow", 1, 5, testing::SlowTestConfig());
  Child child = StartServer(repo.path());
  ASSERT_GT(child.port, 0) << "mdf_server did not start";
  LogReader log(child.log);
  std::unique_ptr<client::MdfClient> client = ConnectTo(child);
  ASSERT_NE(client, nullptr);
  // 1000 steps of 16 chains: about a second on the engine.
  auto stream = client->OpenControlStream(SlowSession(1000, 16));
  ASSERT_TRUE(stream.ok()) << stream.status();
  const absl::Time sent = absl::Now();
  ASSERT_TRUE((*stream)->Send(testing::TestFrame(0)));
  absl::SleepFor(absl::Milliseconds(100));  // Its chunk is on the engine.
  ASSERT_EQ(kill(child.pid, SIGTERM), 0);
  const absl::Time term = absl::Now();
  absl::SleepFor(absl::Milliseconds(200));  // main() polls every 50 ms.

  // New work is refused: a new call, a new stream, and a frame on the open
  // stream (below).
  mdf::v1::SampleActionsRequest call;
  for (int t = 0; t < 2; ++t) *call.add_history() = testing::TestFrame(t);
  call.set_horizon(2);
  call.mutable_sampling()->set_steps(2);
  const absl::Status refused = client->SampleActions(call).status();
  EXPECT_EQ(refused.code(), absl::StatusCode::kUnavailable) << refused;
  const auto second = client->OpenControlStream(SlowSession(2));
  EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable)
      << second.status();
  (*stream)->Send(testing::TestFrame(1));  // Would start another chunk.

  // The chunk in progress arrives whole; it was still being sampled at the
  // signal (the server took longer than the time from send to signal)...
  absl::StatusOr<mdf::v1::ActionChunk> chunk = (*stream)->Read();
  const absl::Time chunk_at = absl::Now();
  ASSERT_TRUE(chunk.ok()) << chunk.status();
  EXPECT_GT(absl::Seconds(chunk->server_latency_seconds()), term - sent);
  EXPECT_EQ(chunk->sequence(), 1u);
  EXPECT_EQ(chunk->observation_frame_seq(), 0u);
  EXPECT_EQ(chunk->actions_size(), 2);
  // ...then the stream ends UNAVAILABLE (retry elsewhere): frame 1 got no
  // chunk.
  EXPECT_EQ((*stream)->Read().status().code(), absl::StatusCode::kOutOfRange);
  const absl::Status ended = (*stream)->Close();
  EXPECT_EQ(ended.code(), absl::StatusCode::kUnavailable) << ended;
  EXPECT_THAT(std::string(ended.message()), HasSubstr("draining"));
  // The robot moves on: an idle connection that still holds finished calls
  // would keep gRPC's stop waiting until the drain deadline.
  stream->reset();
  client.reset();

  EXPECT_EQ(WaitForExit(child), 0);
  // Drained once the chunk was out: the grace (1 s), not the drain deadline.
  EXPECT_LT(absl::Now() - chunk_at, absl::Seconds(5));
  const std::string& text = log.Join();
  EXPECT_EQ(text.find("drain deadline passed"), std::string::npos) << text;
  fclose(child.log);
}

TEST(SigtermDrainTest, StreamStillSamplingAtTheDrainDeadlineEndsInTime) {
  testing::TempDir repo;
  testing::WriteTestModel(repo.path(), "slow", 1, 5, testing::SlowTestConfig());
  Child child = StartServer(repo.path(),
                            "listening grpc_port=", {"--drain_deadline_s=1"});
  ASSERT_GT(child.port, 0) << "mdf_server did not start";
  LogReader log(child.log);
  std::unique_ptr<client::MdfClient> client = ConnectTo(child);
  ASSERT_NE(client, nullptr);
  // 1000 steps of 64 chains: far longer than the drain deadline.
  auto stream = client->OpenControlStream(SlowSession(1000, 64));
  ASSERT_TRUE(stream.ok()) << stream.status();
  ASSERT_TRUE((*stream)->Send(testing::TestFrame(0)));
  absl::SleepFor(absl::Milliseconds(100));
  ASSERT_EQ(kill(child.pid, SIGTERM), 0);
  const absl::Time term = absl::Now();
  EXPECT_EQ((*stream)->Read().status().code(), absl::StatusCode::kOutOfRange);
  const absl::Status ended = (*stream)->Close();
  EXPECT_EQ(ended.code(), absl::StatusCode::kUnavailable) << ended;
  EXPECT_EQ(WaitForExit(child), 0);
  EXPECT_LT(absl::Now() - term, absl::Seconds(3));  // Deadline 1 s.
  const std::string& text = log.Join();
  EXPECT_NE(text.find("drain deadline passed"), std::string::npos) << text;
  fclose(child.log);
}

TEST(SigtermDrainTest, SignalWhileTheFirstModelLoadsExitsAtOnceNonZero) {
  testing::TempDir repo;
  // Big enough that loading and warming it takes a while.
  ModelConfig config = testing::SlowTestConfig();
  config.transformer.d_model = 256;
  config.transformer.num_layers = 8;
  config.transformer.d_ff = 1024;
  testing::WriteTestModel(repo.path(), "big", 1, 5, config);
  // "gRPC on ..." is logged once the ports are bound, before the load.
  Child child = StartServer(repo.path(), "gRPC on ");
  ASSERT_EQ(kill(child.pid, SIGTERM), 0);
  const absl::Time term = absl::Now();
  std::string rest;
  char line[4096];
  while (fgets(line, sizeof(line), child.log) != nullptr) rest += line;
  int status = 0;
  ASSERT_EQ(waitpid(child.pid, &status, 0), child.pid);
  fclose(child.log);
  if (rest.find("listening grpc_port=") != std::string::npos) {
    GTEST_SKIP() << "the model loaded before the signal arrived";
  }
  EXPECT_LT(absl::Now() - term, absl::Seconds(2));
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 1);
  EXPECT_NE(rest.find("signal during start-up"), std::string::npos) << rest;
}

// Runs mdf_server with `flags`; returns its exit status and output.
std::pair<int, std::string> RunServer(const std::string& flags) {
  const std::string command = std::string(MDF_BINARY_DIR) +
                              "/server/mdf_server --metrics_address= "
                              "--grpc_address=127.0.0.1:0 " +
                              flags + " 2>&1";
  FILE* out = popen(command.c_str(), "r");
  std::string text;
  char line[4096];
  while (out != nullptr && fgets(line, sizeof(line), out) != nullptr) {
    text += line;
  }
  const int status = out == nullptr ? -1 : pclose(out);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, text};
}

TEST(MdfServerFlagsTest, NonFiniteOrAbsurdNumericFlagsExitTwoNamingTheFlag) {
  for (const std::string flags :
       {"--drain_deadline_s=nan", "--session_idle_timeout_s=inf",
        "--poll_interval_s=-1", "--first_message_timeout_s=1e300",
        "--max_queue_wait_us=-5", "--threads=100000", "--max_sessions=-1",
        "--max_message_bytes=1", "--default_deadline_ms=-3",
        "--max_concurrent_streams_per_connection=0"}) {
    const auto [code, output] = RunServer(flags);
    EXPECT_EQ(code, 2) << flags << ": " << output;
    const std::string name = flags.substr(0, flags.find('='));
    EXPECT_NE(output.find(name), std::string::npos) << flags << ": " << output;
    EXPECT_NE(output.find("must be in ["), std::string::npos) << output;
  }
  // The admin token may not be the robots' token.
  const auto [code, output] = RunServer("--auth_token=t --admin_token=t");
  EXPECT_EQ(code, 2) << output;
  EXPECT_NE(output.find("--admin_token must differ"), std::string::npos)
      << output;
}

TEST(MdfServerFlagsTest, TokenFilesThatCannotBeUsedExitTwoNamingTheFlag) {
  testing::TempDir dir;
  const std::string empty = dir.path() + "/empty.token";
  std::ofstream(empty) << "\n";
  const std::string good = dir.path() + "/admin.token";
  std::ofstream(good) << "operator-secret\n";
  const std::string missing = dir.path() + "/missing.token";
  for (const auto& [flags, expected] :
       std::vector<std::pair<std::string, std::string>>{
           {"--admin_token_file=" + empty, "is empty"},
           {"--admin_token_file=" + missing, "cannot be read"},
           {"--auth_token_file=" + missing, "--auth_token_file"},
           {"--admin_token=x --admin_token_file=" + good, "not both"},
           // The file's token counts as the flag's: still not the robots'.
           {"--auth_token=operator-secret --admin_token_file=" + good,
            "--admin_token must differ"}}) {
    const auto [code, output] = RunServer(flags);
    EXPECT_EQ(code, 2) << flags << ": " << output;
    EXPECT_NE(output.find(expected), std::string::npos)
        << flags << ": " << output;
    EXPECT_EQ(output.find("operator-secret"), std::string::npos) << output;
  }
}

TEST(MdfServerFlagsTest, AdminTokenFromAFileIsTheAdminCredential) {
  testing::TempDir repo;
  testing::WriteTestModel(repo.path(), "tiny", 1, 5);
  const std::string token_file = repo.path() + "/admin.token";
  std::ofstream(token_file) << "operator-secret\n";  // As a Secret mounts it.
  Child child =
      StartServer(repo.path(),
                  "listening grpc_port=", {"--admin_token_file=" + token_file});
  ASSERT_GT(child.port, 0) << "mdf_server did not start";
  std::thread log_reader([log = child.log] {
    char line[4096];
    while (fgets(line, sizeof(line), log) != nullptr) {
    }
  });
  client::ClientOptions options;
  options.target = absl::StrCat("127.0.0.1:", child.port);
  options.max_attempts = 1;
  options.admin_token = "operator-secret";
  auto client = client::MdfClient::Connect(options);
  ASSERT_TRUE(client.ok());
  absl::StatusOr<mdf::v1::ListModelsResponse> listed = (*client)->ListModels();
  ASSERT_TRUE(listed.ok()) << listed.status();
  EXPECT_EQ(listed->models(0).serving().version(), 1);
  options.admin_token = "operator-secre";  // Any other token is refused.
  auto wrong = client::MdfClient::Connect(options);
  ASSERT_TRUE(wrong.ok());
  EXPECT_EQ((*wrong)->ListModels().status().code(),
            absl::StatusCode::kUnauthenticated);
  ASSERT_EQ(kill(child.pid, SIGTERM), 0);
  int status = 0;
  ASSERT_EQ(waitpid(child.pid, &status, 0), child.pid);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  log_reader.join();
  fclose(child.log);
}

}  // namespace
}  // namespace mdf::serving
