// The simulated cell's modalities (dataset order) on a tiny transformer:
// a random-weight model the loopback tests of sim_client/ serve.
#ifndef MDF_TESTS_SIM_CLIENT_CELL_TEST_MODEL_H_
#define MDF_TESTS_SIM_CLIENT_CELL_TEST_MODEL_H_

#include "sim_client/cell.h"
#include "tests/server/grpc_test_util.h"

namespace mdf::sim {

// The cell's modalities, in dataset order, with a tiny transformer.
inline ModelConfig CellModelConfig() {
  ModelConfig c = serving::testing::ServingTestConfig();
  ModalityConfig& action = c.modalities[3];
  action.raw_dim = action.feature_dim = 6;  // dxyz (m), drotvec (rad)
  action.mean.assign(6, 0.0f);
  action.std.assign(6, 0.01f);
  ModalityConfig proprio = action;
  proprio.name = "proprio";
  proprio.raw_dim = proprio.feature_dim = kProprioDim;
  proprio.mean.assign(kProprioDim, 0.0f);
  proprio.std.assign(kProprioDim, 1.0f);
  for (ModalityConfig& m : c.modalities) {
    if (m.num_points > 0) {
      m.num_points = 512;
      m.cloud_center = {0.55f, 0.0f, 0.05f};
      m.cloud_scale = 0.1f;
    }
  }
  // pcd_partial, pcd_full, wrench, action, proprio, reward.
  c.modalities.insert(c.modalities.begin() + 4, proprio);
  return c;
}

}  // namespace mdf::sim

#endif  // MDF_TESTS_SIM_CLIENT_CELL_TEST_MODEL_H_
