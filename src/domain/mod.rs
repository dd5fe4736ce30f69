//! The problem side: what a state is and how an edge is evaluated.
//!
//! A [`Domain`] is one planning problem instance (its obstacles and its goal). It exposes
//! exactly what the search and the networks need and nothing else:
//!
//! * an observation vector of fixed length for the networks ([`Domain::observe`]),
//! * an action dimension and bounds ([`Domain::action_bounds`]),
//! * a pure, thread-safe edge evaluation ([`Domain::evaluate`]) that returns a [`Transition`],
//! * a goal test on states ([`Domain::is_goal`]) and a distance-to-goal used to pick the best
//!   partial plan when a search stops early,
//! * a [`StateKey`] (a quantised lattice cell) for duplicate detection.
//!
//! Domains never know about networks: the observation vector and the action dimension are the
//! whole contract between a domain and a model.
//!
//! Baselines that use hand-made search (ePA*SE) additionally need a discrete action set and a
//! hand-made heuristic: a domain offers them through the optional [`MotionPrimitives`] trait.

pub mod execution;
pub mod panda;
pub mod pusht;
pub mod spec;
pub mod toy;

use serde::{Deserialize, Serialize};
use std::fmt::Debug;

/// Identity of a continuous state for CLOSED and g-values: a cell of a quantised lattice.
///
/// Two states with the same key are treated as the same search node. Build keys with
/// [`StateKey::quantize`] so that the resolution is explicit.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct StateKey(pub Vec<i64>);

impl StateKey {
    /// Quantises `values` on a lattice of cell size `resolution[i]` per coordinate
    /// (`floor(v / r)`). `resolution` must have the same length as `values` and be positive.
    ///
    /// Non-finite values map to `i64::MIN` / `i64::MAX` cells; domains reject such states
    /// before they reach a key, so this only keeps the function total.
    pub fn quantize(values: &[f64], resolution: &[f64]) -> Self {
        debug_assert_eq!(values.len(), resolution.len());
        StateKey(
            values
                .iter()
                .zip(resolution)
                .map(|(v, r)| {
                    let c = (v / r).floor();
                    if c.is_nan() {
                        i64::MIN
                    } else {
                        // `as` saturates for out-of-range floats.
                        c as i64
                    }
                })
                .collect(),
        )
    }
}

/// The result of simulating one action from one state.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition<S> {
    /// The successor state. Meaningless when `valid` is false (domains return the source state).
    pub next: S,
    /// The cost of the edge (non-negative, finite when `valid`).
    pub cost: f64,
    /// Whether the edge is feasible (inside limits, collision-free, physically admissible).
    pub valid: bool,
}

/// Lower and upper bound of every action coordinate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionBounds {
    /// Lower bound per coordinate.
    pub low: Vec<f32>,
    /// Upper bound per coordinate.
    pub high: Vec<f32>,
}

impl ActionBounds {
    /// The symmetric box `[-1, 1]^dim`, the convention of tanh-squashed actors.
    pub fn unit(dim: usize) -> Self {
        ActionBounds {
            low: vec![-1.0; dim],
            high: vec![1.0; dim],
        }
    }

    /// Whether every coordinate of `a` is finite and inside the bounds.
    pub fn contains(&self, a: &[f32]) -> bool {
        a.len() == self.low.len()
            && a.iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(x, (lo, hi))| x.is_finite() && *x >= *lo && *x <= *hi)
    }
}

/// A description of the goal, for reports and JSON output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// What the target is (e.g. `"disc"`, `"tcp-position"`, `"block-pose"`).
    pub kind: String,
    /// Target coordinates in the domain's units.
    pub target: Vec<f64>,
    /// Success tolerance in the domain's units (a radius, a distance, an overlap fraction).
    pub tolerance: f64,
}

/// Why a domain rejected a configuration or a start state.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DomainError {
    /// The start state is invalid (in collision, outside the limits, not finite).
    #[error("invalid start state: {0}")]
    InvalidStart(String),
    /// The goal is impossible by construction (outside the workspace or joint limits).
    #[error("invalid goal: {0}")]
    InvalidGoal(String),
    /// The domain's configuration is malformed.
    #[error("invalid domain configuration: {0}")]
    InvalidConfig(String),
}

/// A planning problem instance. Implementations must be pure: [`Domain::evaluate`] is a function
/// of `(state, action)` alone, callable from many threads at once with no lock.
pub trait Domain: Send + Sync {
    /// A state of the problem.
    type State: Clone + Debug + Send + Sync;

    /// A short name (`"toy"`, `"panda-shelf"`, `"pusht"`).
    fn name(&self) -> &str;

    /// The start state of this instance.
    fn start(&self) -> Self::State;

    /// Checks that `state` can start a search (finite, inside limits, collision-free).
    fn check_start(&self, state: &Self::State) -> Result<(), DomainError>;

    /// Length of the observation vector written by [`Domain::observe`].
    fn observation_dim(&self) -> usize;

    /// Writes the observation of `state` for the networks into `out` (cleared first; exactly
    /// [`Domain::observation_dim`] values afterwards).
    fn observe(&self, state: &Self::State, out: &mut Vec<f32>);

    /// Dimension of an action.
    fn action_dim(&self) -> usize;

    /// Bounds of every action coordinate. Actions outside are clamped or rejected, as the
    /// domain documents.
    fn action_bounds(&self) -> ActionBounds;

    /// Simulates `action` from `state`. Pure and thread-safe; must not panic on any finite or
    /// non-finite action (a non-finite action is an invalid transition).
    fn evaluate(&self, state: &Self::State, action: &[f32]) -> Transition<Self::State>;

    /// The goal test (applied to successor states).
    fn is_goal(&self, state: &Self::State) -> bool;

    /// A non-negative measure of how far `state` is from the goal (0 at the goal). Used only to
    /// choose the best partial plan when a search stops without a solution.
    fn distance_to_goal(&self, state: &Self::State) -> f64;

    /// The duplicate-detection key of `state` (a quantised lattice cell).
    fn state_key(&self, state: &Self::State) -> StateKey;

    /// The state as plain numbers, for reports and JSON.
    fn state_to_vec(&self, state: &Self::State) -> Vec<f64>;

    /// A description of the goal, for reports and JSON.
    fn goal(&self) -> Goal;

    /// The domain's motion primitives, when it has them: a domain that implements
    /// [`MotionPrimitives`] returns `Some(self)`. ePA*SE plans with nothing else (it refuses a
    /// domain without them), and PACHS's recovery expansions fall back on them (without them it
    /// recovers with the proposer's actions alone); no other algorithm asks. Default: none.
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = Self::State>> {
        None
    }
}

/// The domains of this crate, by name: the one place a domain's name string is read
/// (`"toy"`, `"panda-shelf"`, `"pusht"` in JSON, on the command line and in model cards), and
/// what belongs to a domain as a whole rather than to one problem of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DomainKind {
    /// [`toy::ToyDomain`]: a point mass among discs.
    Toy,
    /// [`panda::PandaDomain`]: a 7-DoF Franka Panda reaching into a shelf.
    PandaShelf,
    /// [`pusht::PushTDomain`]: pushing a T-shaped block onto a goal pose.
    Pusht,
}

impl DomainKind {
    /// Every domain, in a fixed order.
    pub const ALL: [DomainKind; 3] = [DomainKind::Toy, DomainKind::PandaShelf, DomainKind::Pusht];

    /// The name (`toy`, `panda-shelf`, `pusht`).
    pub fn name(self) -> &'static str {
        match self {
            DomainKind::Toy => "toy",
            DomainKind::PandaShelf => "panda-shelf",
            DomainKind::Pusht => "pusht",
        }
    }

    /// The rollout horizon of the domain's searches unless a request sets one: 200 steps on
    /// PushT, 100 on the toy and on Panda-Shelf.
    pub fn default_horizon(self) -> usize {
        match self {
            DomainKind::Pusht => 200,
            DomainKind::Toy | DomainKind::PandaShelf => 100,
        }
    }

    /// The length of an action of the domain ([`Domain::action_dim`] of each of its problems):
    /// 2 on the toy and PushT (a displacement), 7 on Panda-Shelf (joint increments).
    pub fn action_dim(self) -> usize {
        match self {
            DomainKind::Toy | DomainKind::Pusht => 2,
            DomainKind::PandaShelf => panda::kinematics::DOF,
        }
    }

    /// The length of a state in its [`Domain::state_to_vec`] layout: the toy's point (2),
    /// PushT's pusher and block pose (5), the Panda's joint angles (7).
    pub fn state_dim(self) -> usize {
        match self {
            DomainKind::Toy => 2,
            DomainKind::Pusht => 5,
            DomainKind::PandaShelf => panda::kinematics::DOF,
        }
    }

    /// The observation layout this build's domain gives a model: (name, version).
    pub fn observation_layout(self) -> (&'static str, u32) {
        match self {
            DomainKind::Toy => ("toy", 1),
            DomainKind::PandaShelf => ("panda-shelf", panda::OBSERVATION_VERSION),
            DomainKind::Pusht => ("pusht", pusht::OBSERVATION_VERSION),
        }
    }

    /// The file stem of the domain's shipped model in `weights/` (`panda_shelf`), if it has one.
    pub fn shipped_model(self) -> Option<&'static str> {
        match self {
            DomainKind::Toy => None,
            DomainKind::PandaShelf => Some("panda_shelf"),
            DomainKind::Pusht => Some("pusht"),
        }
    }
}

impl std::fmt::Display for DomainKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for DomainKind {
    type Err = crate::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        DomainKind::ALL
            .into_iter()
            .find(|d| d.name() == s)
            .ok_or_else(|| crate::util::UnknownName::new("domain", s, "toy, panda-shelf, pusht"))
    }
}

/// The rollout horizon of a domain's searches unless a request sets one
/// ([`DomainKind::default_horizon`]; an unknown name: 100).
pub fn default_horizon(domain: &str) -> usize {
    domain
        .parse::<DomainKind>()
        .map_or(100, DomainKind::default_horizon)
}

/// The hand-made side of a domain, for ePA*SE-style baselines: a discrete action set and a
/// hand-made heuristic.
pub trait MotionPrimitives: Domain {
    /// The discrete action set (each inside [`Domain::action_bounds`]).
    fn primitives(&self) -> Vec<Vec<f32>>;

    /// A hand-made estimate of the cost-to-go from `state` (non-negative, 0 at the goal).
    fn heuristic(&self, state: &Self::State) -> f64;
}

/// Synthetic CPU work that stands in for expensive edge evaluation (physics, collision checks).
///
/// The work is real arithmetic whose result is fed to [`std::hint::black_box`], never a sleep,
/// so it scales with cores exactly as a physics step would.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SyntheticWork {
    /// Iterations of the mixing loop per edge (0 = no extra work).
    pub iterations: u64,
}

impl SyntheticWork {
    /// No extra work.
    pub const NONE: SyntheticWork = SyntheticWork { iterations: 0 };

    /// Runs the work once; returns a value that depends on every iteration.
    #[inline(never)]
    pub fn run(&self, seed: u64) -> u64 {
        let mut x = seed ^ 0x9E37_79B9_7F4A_7C15;
        for i in 0..self.iterations {
            // splitmix64-style mixing: cheap, not vectorisable away, data-dependent.
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15 ^ i);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x = z ^ (z >> 31);
        }
        std::hint::black_box(x)
    }

    /// Measures how many iterations take `target` of CPU time on this machine (single thread,
    /// best of a few trials, so that background load biases towards *less* work, not more).
    pub fn calibrate(target: std::time::Duration) -> SyntheticWork {
        let probe = SyntheticWork {
            iterations: 200_000,
        };
        probe.run(1); // warm up
        let mut best = f64::INFINITY;
        for t in 0..5 {
            let start = std::time::Instant::now();
            probe.run(t);
            best = best.min(start.elapsed().as_secs_f64());
        }
        let per_iter = best / probe.iterations as f64;
        SyntheticWork {
            iterations: (target.as_secs_f64() / per_iter).round().max(1.0) as u64,
        }
    }
}
