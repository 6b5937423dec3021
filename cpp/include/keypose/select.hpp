#pragma once
//! Propose-filter-generate, the filter (docs/transfer.md, "The filter"): keypose candidates of
//! many states clustered into orientation modes and one chosen per state from the modes'
//! reachable members. Plain C++17; the reachability of each candidate comes from the caller
//! (a ReachMap query of the target robot), so this subsystem needs no robot model.
//!
//! Per state, with N candidates (position p in m, 6-D rotation, confidence c, reachable flag):
//!  1. Candidates are visited in order of confidence, highest first (ties: lower index first).
//!  2. A visited candidate joins, among the modes whose representative lies within both
//!     thresholds (|p - p_rep| <= distance_threshold and angle(R, R_rep) <= angle_threshold),
//!     the one with the smallest normalised distance |p - p_rep| / distance_threshold +
//!     angle / angle_threshold (ties: the older mode). With no such mode it founds a new mode
//!     and becomes its representative, unless max_modes exist already; then it joins the mode
//!     of the smallest normalised distance. Representatives are thus the most confident members.
//!  3. A mode's score is (number of its reachable members) x exp(best confidence among them);
//!     exp keeps the factor positive and monotone for the predictor's confidences (minus a
//!     residual, <= 0). A mode with no reachable member scores 0.
//!  4. The chosen candidate is the most confident reachable member of the best-scoring mode
//!     (ties: the older mode). When no candidate is reachable it is the most confident
//!     candidate overall and the state is flagged as a fallback.
//! Angles are geodesic, between the Gram-Schmidt rotations of the 6-D vectors, so the result is
//! the same in the hand and the grip-site frame (a constant offset cancels).

#include <cstdint>

namespace keypose::select {

struct FilterOptions {
  int max_modes = 3;
  double angle_threshold = 0.3490658503988659;  //!< rad (20 degrees)
  double distance_threshold = 0.05;             //!< m
  int threads = 0;                              //!< OpenMP threads over states; 0: the default
};

//! Outputs of filter_candidates; each pointer may be null except `chosen`.
struct FilterOutputs {
  int* chosen = nullptr;             //!< (B,) index of the chosen candidate
  std::uint8_t* fallback = nullptr;  //!< (B,) 1 when no candidate was reachable
  int* mode = nullptr;               //!< (B, N) mode of each candidate, 0..n_modes-1
  int* n_modes = nullptr;            //!< (B,)
  double* score = nullptr;           //!< (B, max_modes) mode scores, 0 for absent modes
};

//! The filter over B states of N candidates: positions (B, N, 3), r6d (B, N, 6), confidence
//! (B, N), reachable (B, N) as 0 / 1, all row-major. Throws std::invalid_argument on bad sizes
//! or options and on a non-finite input, naming the state and the candidate.
void filter_candidates(const double* positions, const double* r6d, const double* confidence,
                       const std::uint8_t* reachable, int batch, int candidates, const FilterOptions& options,
                       const FilterOutputs& out);

}  // namespace keypose::select
