// ServingCore without gRPC: where a request is built (serving_core.h): a
// request without point clouds on the caller's thread, one with clouds on the
// worker pool; the inline path still samples on the engine, repeatably.
#include "server/serving_core.h"

#include <atomic>
#include <memory>
#include <thread>

#include "absl/synchronization/notification.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/test_model.h"

namespace mdf::serving {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

class ServingCoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    testing::WriteTestModel(repo_.path(), "tiny", 1);
    ModelManagerOptions options;
    options.repository = repo_.path();
    manager_ = std::make_unique<ModelManager>(options, nullptr);
    ASSERT_THAT(manager_->LoadInitial(), IsOk());
    core_ = std::make_unique<ServingCore>(ServingCoreOptions{}, manager_.get(),
                                          nullptr);
  }

  struct Outcome {
    absl::Status status;
    std::thread::id done_thread;
    bool done_before_return = false;
    mdf::v1::SampleActionsResponse response;
  };

  Outcome Run(const mdf::v1::SampleActionsRequest& request) {
    Outcome out;
    absl::Notification done;
    std::atomic<bool> returned{false};
    core_->SampleActions(&request, &out.response, CallContext{},
                         [&](absl::Status status) {
                           out.status = std::move(status);
                           out.done_thread = std::this_thread::get_id();
                           out.done_before_return = !returned.load();
                           done.Notify();
                         });
    returned = true;
    done.WaitForNotification();
    return out;
  }

  // History frames with every vector sensor; clouds only when asked.
  static mdf::v1::SampleActionsRequest Request(int horizon, bool clouds) {
    mdf::v1::SampleActionsRequest r;
    for (int t = 0; t < 2; ++t) {
      mdf::v1::Frame* f = r.add_history();
      *f = testing::TestFrame(t);
      if (!clouds) f->clear_pcd_partial();
    }
    r.set_horizon(horizon);
    r.mutable_sampling()->set_steps(4);
    r.mutable_sampling()->set_seed(3);
    return r;
  }

  testing::TempDir repo_;
  std::unique_ptr<ModelManager> manager_;
  std::unique_ptr<ServingCore> core_;
};

TEST_F(ServingCoreTest, CloudlessRequestIsValidatedOnTheCallersThread) {
  const Outcome out = Run(Request(/*horizon=*/99, /*clouds=*/false));
  EXPECT_THAT(out.status, StatusIs(absl::StatusCode::kInvalidArgument,
                                   HasSubstr("horizon")));
  EXPECT_EQ(out.done_thread, std::this_thread::get_id());
  EXPECT_TRUE(out.done_before_return);
}

TEST_F(ServingCoreTest, RequestWithACloudIsValidatedOnTheWorkerPool) {
  const Outcome out = Run(Request(/*horizon=*/99, /*clouds=*/true));
  EXPECT_THAT(out.status, StatusIs(absl::StatusCode::kInvalidArgument,
                                   HasSubstr("horizon")));
  EXPECT_NE(out.done_thread, std::this_thread::get_id());
}

TEST_F(ServingCoreTest, CloudlessRequestIsSampledOnTheEngineAndRepeatable) {
  const Outcome a = Run(Request(/*horizon=*/2, /*clouds=*/false));
  ASSERT_THAT(a.status, IsOk());
  EXPECT_NE(a.done_thread, std::this_thread::get_id());  // An engine thread.
  ASSERT_EQ(a.response.actions_size(), 2);
  const Outcome b = Run(Request(/*horizon=*/2, /*clouds=*/false));
  ASSERT_THAT(b.status, IsOk());
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(a.response.actions(i).values(0), b.response.actions(i).values(0));
  }
  // The discarded camera is not a zero cloud: with the cloud the actions
  // differ (same seed).
  const Outcome c = Run(Request(/*horizon=*/2, /*clouds=*/true));
  ASSERT_THAT(c.status, IsOk());
  EXPECT_NE(a.response.actions(0).values(0), c.response.actions(0).values(0));
}

}  // namespace
}  // namespace mdf::serving
