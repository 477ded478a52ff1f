// The operator tools as users run them: the real mdfctl and mdf_load
// binaries against an in-process server on loopback with a tiny model.
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "tests/server/grpc_test_util.h"

namespace mdf::client {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

struct ToolRun {
  int exit_code = -1;
  std::string output;  // stdout + stderr
};

ToolRun RunTool(const std::string& tool, const std::string& args) {
  const std::string cmd =
      absl::StrCat(MDF_BINARY_DIR, "/client/", tool, " ", args, " 2>&1");
  ToolRun run;
  FILE* pipe = popen(cmd.c_str(), "r");
  if (pipe == nullptr) return run;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), pipe)) > 0) {
    run.output.append(buf.data(), n);
  }
  const int status = pclose(pipe);
  run.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return run;
}

class CliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    serving::testing::WriteTestModel(repo_.path(), "tiny", 1, 3);
    server_ = std::make_unique<serving::testing::TestServer>(
        serving::testing::LoopbackOptions(repo_.path()));
    target_ = absl::StrCat("--target=127.0.0.1:", server_->server->grpc_port());
  }
  serving::testing::TempDir repo_;
  std::unique_ptr<serving::testing::TestServer> server_;
  std::string target_;
};

TEST_F(CliTest, MdfctlInfoAndHealthDescribeTheServedModel) {
  const ToolRun info = RunTool("mdfctl", "info " + target_);
  EXPECT_EQ(info.exit_code, 0) << info.output;
  EXPECT_THAT(info.output, HasSubstr("model tiny version 1"));
  EXPECT_THAT(info.output, HasSubstr("pcd_partial"));
  EXPECT_THAT(info.output, HasSubstr("wrench"));
  const ToolRun health = RunTool("mdfctl", "health " + target_);
  EXPECT_EQ(health.exit_code, 0) << health.output;
  EXPECT_THAT(health.output, HasSubstr("SERVING"));
  const ToolRun live =
      RunTool("mdfctl", "health --service=liveness " + target_);
  EXPECT_EQ(live.exit_code, 0) << live.output;
}

TEST_F(CliTest, MdfctlSamplesActionsAndScoresAnomalies) {
  const ToolRun sample = RunTool(
      "mdfctl", "sample-actions --history=2 --horizon=3 --steps=5 " + target_);
  EXPECT_EQ(sample.exit_code, 0) << sample.output;
  EXPECT_THAT(sample.output, HasSubstr("action[0]"));
  EXPECT_THAT(sample.output, HasSubstr("action[2]"));
  EXPECT_THAT(sample.output, Not(HasSubstr("action[3]")));

  const ToolRun anomaly =
      RunTool("mdfctl", "score-anomaly --history=3 --draws=1 " + target_);
  EXPECT_EQ(anomaly.exit_code, 0) << anomaly.output;
  EXPECT_THAT(anomaly.output, HasSubstr("argmax"));
  EXPECT_THAT(anomaly.output, HasSubstr("wrench"));
}

TEST_F(CliTest, MdfctlWritesTheEstimatedCloudAsPly) {
  const std::string ply = repo_.path() + "/estimate.ply";
  const ToolRun run = RunTool(
      "mdfctl", absl::StrCat("estimate-state --history=2 --steps=3 --ply=", ply,
                             " ", target_));
  EXPECT_EQ(run.exit_code, 0) << run.output;
  std::ifstream in(ply);
  ASSERT_TRUE(in) << run.output;
  std::string magic;
  std::getline(in, magic);
  EXPECT_EQ(magic, "ply");
}

TEST_F(CliTest, MdfctlReportsBadRequestsWithTheServerMessage) {
  const ToolRun run = RunTool(
      "mdfctl", "sample-actions --history=5 --horizon=5 --steps=5 " + target_);
  EXPECT_NE(run.exit_code, 0);
  EXPECT_THAT(run.output, HasSubstr("INVALID_ARGUMENT"));
}

TEST_F(CliTest, MdfLoadUnaryAndStreamWriteJsonReports) {
  const std::string unary_json = repo_.path() + "/unary.json";
  const ToolRun unary = RunTool(
      "mdf_load",
      absl::StrCat("--mode=unary --concurrency=2 --duration_s=1 --warmup_s=0.2 "
                   "--steps=3 --horizon=2 --json_out=",
                   unary_json, " ", target_));
  ASSERT_EQ(unary.exit_code, 0) << unary.output;
  const nlohmann::json u = nlohmann::json::parse(std::ifstream(unary_json));
  EXPECT_GT(u["rps"].get<double>(), 0.0);
  EXPECT_GT(u["latency"]["count"].get<int>(), 0);
  EXPECT_GT(u["codes"]["OK"].get<int>(), 0) << u.dump();
  EXPECT_EQ(u["codes"].size(), 1u) << u.dump();  // nothing but OK

  const std::string stream_json = repo_.path() + "/stream.json";
  const ToolRun stream = RunTool(
      "mdf_load",
      absl::StrCat("--mode=stream --sessions=2 --stream_hz=10 --duration_s=1 "
                   "--warmup_s=0.2 --steps=3 --horizon=2 --json_out=",
                   stream_json, " ", target_));
  ASSERT_EQ(stream.exit_code, 0) << stream.output;
  const nlohmann::json s = nlohmann::json::parse(std::ifstream(stream_json));
  EXPECT_GT(s["chunks"].get<int>(), 0) << s.dump();
  EXPECT_GE(s["late_chunk_rate"].get<double>(), 0.0);
}

}  // namespace
}  // namespace mdf::client
