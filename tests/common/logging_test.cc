#include "common/logging.h"

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

TEST(InitLoggingTest, RejectsUnknownLevelAndNamesChoices) {
  EXPECT_THAT(InitLogging("loud"), StatusIs(absl::StatusCode::kInvalidArgument,
                                            HasSubstr("'loud'")));
}

TEST(InitLoggingTest, SetsRequestedLevelAndCanBeCalledAgain) {
  ASSERT_THAT(InitLogging("warn"), IsOk());
  EXPECT_EQ(spdlog::get_level(), spdlog::level::warn);
  ASSERT_THAT(InitLogging("off"), IsOk());
  EXPECT_EQ(spdlog::get_level(), spdlog::level::off);
}

}  // namespace
}  // namespace mdf
