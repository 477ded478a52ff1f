// Flag lists: integers in order, empty parts skipped, a bad part named.
#include "common/parse_ints.h"

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOkAndHolds;
using ::mdf::testing::StatusIs;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;

TEST(ParseIntsTest, ReadsCommaSeparatedIntegersInOrder) {
  EXPECT_THAT(ParseInts("300,500,700", "levels"),
              IsOkAndHolds(ElementsAre(300, 500, 700)));
  EXPECT_THAT(ParseInts("1,,2,", "history"), IsOkAndHolds(ElementsAre(1, 2)));
  EXPECT_THAT(ParseInts("", "levels"), IsOkAndHolds(IsEmpty()));
}

TEST(ParseIntsTest, NamesTheFlagAndTheBadPart) {
  EXPECT_THAT(ParseInts("1,x2", "history"),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("--history: 'x2' is not an integer")));
}

}  // namespace
}  // namespace mdf
