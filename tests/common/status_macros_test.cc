#include "common/status_macros.h"

#include <memory>
#include <string>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::IsOkAndHolds;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;
using ::testing::Not;

absl::StatusOr<int> ParsePositive(int v) {
  if (v <= 0) return absl::InvalidArgumentError("value must be positive");
  return v;
}

absl::Status CheckPositive(int v, int* calls) {
  ++*calls;
  return v > 0 ? absl::OkStatus() : absl::OutOfRangeError("not positive");
}

absl::StatusOr<int> Doubled(int v) {
  MDF_ASSIGN_OR_RETURN(const int parsed, ParsePositive(v));
  return 2 * parsed;
}

absl::Status Chain(int v, int* calls) {
  MDF_RETURN_IF_ERROR(CheckPositive(v, calls));
  MDF_RETURN_IF_ERROR(CheckPositive(v - 1, calls));
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<int>> MakeBox(int v) {
  if (v < 0) return absl::NotFoundError("no box");
  return std::make_unique<int>(v);
}

absl::StatusOr<int> Unbox(int v) {
  std::unique_ptr<int> box;
  MDF_ASSIGN_OR_RETURN(box, MakeBox(v));  // Assigns to an existing variable.
  return *box;
}

absl::Status ForwardStatusOr(int v) {
  MDF_RETURN_IF_ERROR(ParsePositive(v));
  return absl::OkStatus();
}

TEST(AssignOrReturnTest, AssignsValueOnSuccess) {
  EXPECT_THAT(Doubled(21), IsOkAndHolds(42));
}

TEST(AssignOrReturnTest, PropagatesErrorUnchanged) {
  EXPECT_THAT(Doubled(-1), StatusIs(absl::StatusCode::kInvalidArgument,
                                    "value must be positive"));
}

TEST(AssignOrReturnTest, MovesMoveOnlyValuesIntoExistingVariable) {
  EXPECT_THAT(Unbox(7), IsOkAndHolds(7));
  EXPECT_THAT(Unbox(-7), StatusIs(absl::StatusCode::kNotFound));
}

TEST(ReturnIfErrorTest, StopsAtFirstErrorAndEvaluatesOnce) {
  int calls = 0;
  EXPECT_THAT(Chain(1, &calls), StatusIs(absl::StatusCode::kOutOfRange));
  EXPECT_EQ(calls, 2);
  calls = 0;
  EXPECT_THAT(Chain(0, &calls), StatusIs(absl::StatusCode::kOutOfRange));
  EXPECT_EQ(calls, 1);
  calls = 0;
  EXPECT_THAT(Chain(5, &calls), IsOk());
  EXPECT_EQ(calls, 2);
}

TEST(ReturnIfErrorTest, AcceptsStatusOr) {
  EXPECT_THAT(ForwardStatusOr(3), IsOk());
  EXPECT_THAT(ForwardStatusOr(0), StatusIs(absl::StatusCode::kInvalidArgument,
                                           HasSubstr("positive")));
}

TEST(StatusIsTest, RejectsWrongCodeOrMessage) {
  const absl::Status status = absl::UnavailableError("draining");
  EXPECT_THAT(status, StatusIs(absl::StatusCode::kUnavailable, "draining"));
  EXPECT_THAT(status, Not(StatusIs(absl::StatusCode::kInternal)));
  EXPECT_THAT(status, Not(StatusIs(absl::StatusCode::kUnavailable, "other")));
  EXPECT_THAT(status, Not(IsOk()));
}

TEST(StatusIsTest, ExplainsMismatch) {
  const ::testing::Matcher<absl::Status> matcher =
      StatusIs(absl::StatusCode::kOk);
  ::testing::StringMatchResultListener listener;
  EXPECT_FALSE(matcher.MatchAndExplain(absl::InternalError("boom"), &listener));
  EXPECT_THAT(listener.str(), HasSubstr("boom"));
}

TEST(IsOkAndHoldsTest, RejectsErrorAndWrongValue) {
  const absl::StatusOr<int> error = absl::InternalError("x");
  EXPECT_THAT(error, Not(IsOkAndHolds(1)));
  const absl::StatusOr<int> value = 2;
  EXPECT_THAT(value, Not(IsOkAndHolds(1)));
}

}  // namespace
}  // namespace mdf
