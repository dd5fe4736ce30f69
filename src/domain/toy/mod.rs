//! The toy domain: a point mass in a 2-D box among disc obstacles.
//!
//! * State: position `(x, y)` in the box `[0, width] x [0, height]`.
//! * Action: 2-D in `[-1, 1]^2` (coordinates outside are clamped), scaled by `max_step`: the
//!   point moves by `a * max_step` along a straight segment.
//! * Cost: the segment's length (so a plan's cost is its path length).
//! * Valid: the segment stays inside the box and does not touch any disc (exact
//!   segment-to-disc distance; the box is convex, so checking the end point suffices).
//! * Goal: the point is within `goal_radius` of the goal centre.
//! * Observation (6 values, raw units): `[x, y, goal_x, goal_y, goal_x - x, goal_y - y]`.
//! * State key: `(x, y)` quantised on a square lattice of `key_resolution`.
//!
//! Evaluation is cheap (a few hundred nanoseconds); [`ToyConfig::work`] adds a configurable
//! amount of real CPU work per edge to stand in for physics.
//!
//! [`ToyProposer`] is the hand-made proposer for this domain: noisy goal-directed actions and
//! `Q(s, a) = |step| + max(0, |goal - (s + step)| - goal_radius)`, an admissible estimate of the
//! cost-to-go (it ignores obstacles).
//!
//! Files: `instances.rs` (the configuration, its disc obstacles, the named and random
//! instances), `domain.rs` (the validated domain: validity, cost, goal, observation) and
//! `proposer.rs` (the hand-made proposer and its critics).

mod domain;
mod instances;
pub mod problem;
mod proposer;

pub use domain::ToyDomain;
pub use instances::{point_segment_distance, Disc, ToyConfig};
pub use proposer::{DistanceField, ToyCritic, ToyProposer};

use serde::{Deserialize, Serialize};

/// A state of the toy domain: a position.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToyState {
    /// x coordinate.
    pub x: f64,
    /// y coordinate.
    pub y: f64,
}
