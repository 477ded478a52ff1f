// Scripted insertion expert with privileged state (hole pose, peg tip):
// approach above the hole → align → descend under compliance → spiral
// search if the peg lands on the rim → insert. It acts only through
// Cell::Step() actions (no teleporting, collisions always on), so its
// demonstrations carry realistic F/T and point clouds.
//
// The expert's estimate of the hole position is perturbed (Gaussian,
// hole_noise_std per axis, clipped to 2.5σ) as a real perception estimate
// would be; that is what makes the spiral search necessary in some episodes.
//
// Thread-safety: one Expert per Cell.
#ifndef MDF_SIM_CLIENT_EXPERT_H_
#define MDF_SIM_CLIENT_EXPERT_H_

#include <cstdint>
#include <random>

#include "Eigen/Core"
#include "nlohmann/json.hpp"
#include "sim_client/cell.h"

namespace mdf::sim {

struct ExpertConfig {
  double hole_noise_std = 0.0006;  // m
  double approach_height = 0.015;  // tip above the entrance before descent
  // Longest approach move per policy step (m, 3-D). Short, so the lateral
  // offset closes gradually over the whole approach: the demonstrations then
  // cover many states with the peg off the hole axis at every height (with
  // one 20 mm jump a learned policy never sees them and cannot recover).
  double approach_step = 0.008;
  double descend_step = 0.006;       // m per policy step in free space
  double press_offset = 0.006;       // target below the tip when in contact
  double spiral_pitch = 0.0006;      // m per turn
  double spiral_step = 0.0008;       // arc length per policy step (m)
  double search_gain = 3.0;          // lateral over-drive during the search
  double spiral_max_radius = 0.004;  // m; the spiral starts over beyond it
  // DART (Laskey et al., "DART: Noise Injection for Robust Imitation
  // Learning", CoRL 2017): std (m, per base x and y) of Gaussian noise added
  // to the *executed* lateral action while approaching and descending, so
  // the demonstrations visit states off the expert's path (the peg 1–2 mm off
  // the hole just above the plate, where a learned policy lands) and record
  // there the expert's own correction. 0 = off. Used by
  // RecordExpertEpisode, which records the noise-free action.
  double dart_noise_std = 0.0;
  // One lateral kick instead (std, m, per axis): added to the executed
  // action at the k-th step of the descent, k uniform in {0, 1, 2}, so the
  // peg is off the hole just above the plate once per episode. Per-step
  // noise also makes the *future* actions of a training chunk corrections
  // of noise the policy never meets; a single kick leaves them clean.
  double dart_kick_std = 0.0;
};

// Recorded with datasets (env "expert"), so a model's provenance says which
// demonstrations it learned from.
nlohmann::json ToJson(const ExpertConfig& c);

class Expert {
 public:
  enum class Phase { kApproach, kDescend, kSearch, kInsert };

  explicit Expert(const ExpertConfig& config = {}) : config_(config) {}

  // Call after every Cell::Reset(); draws the hole estimate from `seed`.
  void Reset(const Cell& cell, uint64_t seed);
  // Action for the cell's current state.
  Vector6d Act(const Cell& cell);
  Phase phase() const { return phase_; }

 private:
  ExpertConfig config_;
  Eigen::Vector3d hole_estimate_ = Eigen::Vector3d::Zero();
  Phase phase_ = Phase::kApproach;
  double spiral_angle_ = 0.0;
  int stall_steps_ = 0;
  double last_depth_ = 0.0;
};

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_EXPERT_H_
