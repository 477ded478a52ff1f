#include "sim_client/expert.h"

#include <cstdio>

#include "common/status_matchers.h"
#include "gtest/gtest.h"
#include "sim_client/cell.h"

namespace mdf::sim {
namespace {

using ::mdf::testing::IsOk;

int CountSuccesses(double clearance, int first_seed, int n) {
  CellConfig c;
  c.world.hole_clearance = clearance;
  auto cell = Cell::Create(c);
  EXPECT_THAT(cell, IsOk());
  int ok = 0;
  for (int s = first_seed; s < first_seed + n; ++s) {
    EXPECT_THAT((*cell)->Reset(s), IsOk());
    Expert e;
    e.Reset(**cell, s);
    while (!(*cell)->done()) {
      EXPECT_THAT((*cell)->Step(e.Act(**cell)), IsOk());
    }
    ok += (*cell)->success();
  }
  return ok;
}

TEST(ExpertTest, InsertsAtLeast95PercentOver100SeedsAtDefaultClearance) {
  const int ok = CountSuccesses(0.0005, 0, 100);
  RecordProperty("successes", ok);
  std::printf("expert: %d/100 successes at 0.5 mm clearance\n", ok);
  EXPECT_GE(ok, 95);
}

TEST(ExpertTest, InsertsAtTightClearanceOf0p2mm) {
  const int ok = CountSuccesses(0.0002, 1000, 20);
  std::printf("expert: %d/20 successes at 0.2 mm clearance\n", ok);
  EXPECT_GE(ok, 18);
}

}  // namespace
}  // namespace mdf::sim
