//! Panda-Shelf: the 7-DoF Franka Panda moves its TCP to a target inside a shelf, collision-free.
//!
//! * State: the joint configuration `q` (7 values, radians).
//! * Action: 7-D in `[-1, 1]` (coordinates outside are clamped), scaled by `max_step`
//!   (0.05 rad): the arm moves along the straight joint-space segment `q -> q + a * max_step`.
//! * Valid: every configuration along the segment, checked at `check_resolution` (0.01 rad,
//!   max-norm) and at both ends, is inside the joint limits and collision-free
//!   ([`collision::CollisionChecker`]).
//! * Cost: the joint-space Euclidean length of the segment, `|a * max_step|` (radians). Chosen
//!   over TCP travel because it is what the arm actually moves, it is cheap, and it keeps
//!   costs of different edges comparable whatever the arm's posture.
//! * Goal: the TCP within `goal_tolerance` (0.05 m) of the goal position.
//! * State key: `q` quantised on a lattice of `key_resolution` (0.025 rad, half the step).
//! * Observation (16 values; the contract with the models, layout version 1):
//!   `[q1..q7, tcp_x, tcp_y, tcp_z, goal_x, goal_y, goal_z, goal_x - tcp_x, goal_y - tcp_y,
//!   goal_z - tcp_z]` (radians, metres, base frame).
//!
//! For ePA*SE: 14 motion primitives (+/- `max_step` on one joint) and the voxel BFS heuristic of
//! [`heuristic::VoxelHeuristic`], in metres times `cost_per_metre`.

pub mod collision;
pub mod execution;
pub mod heuristic;
pub mod kinematics;
pub mod lanes;
pub mod problem;
pub mod proposer;
pub mod scene;
pub mod shelf;
pub mod spheres;

use super::{ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, Transition};
use collision::CollisionChecker;
use glam::DVec3;
use heuristic::VoxelHeuristic;
use kinematics::{first_limit_violation, tcp_position, DOF, Q_MAX, Q_MIN};
use scene::Scene;
use serde::{Deserialize, Serialize};

/// Version of the observation layout (bump when it changes).
pub const OBSERVATION_VERSION: u32 = 1;
/// Length of the observation.
pub const OBSERVATION_DIM: usize = 16;

/// Parameters of the Panda domain (everything but the scene, start and goal).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PandaConfig {
    /// Largest joint motion of one step, radians.
    pub max_step: f64,
    /// Collision-check resolution along an edge, radians (max-norm).
    pub check_resolution: f64,
    /// Lattice cell of the state key, radians.
    pub key_resolution: f64,
    /// Success radius around the goal, metres.
    pub goal_tolerance: f64,
    /// Conversion of TCP metres to cost (radians) in the hand-made heuristic and proposer
    /// (4 rad/m: roughly the joint motion a metre of TCP travel takes in this workspace).
    pub cost_per_metre: f64,
    /// Voxel size of the BFS heuristic, metres.
    pub voxel: f64,
    /// Obstacle inflation of the BFS heuristic, metres.
    pub voxel_inflation: f64,
}

impl Default for PandaConfig {
    fn default() -> Self {
        PandaConfig {
            max_step: 0.05,
            check_resolution: 0.01,
            key_resolution: 0.025,
            goal_tolerance: 0.05,
            cost_per_metre: 4.0,
            voxel: 0.04,
            voxel_inflation: 0.03,
        }
    }
}

/// A Panda planning problem: a scene, a start configuration and a goal TCP position.
#[derive(Clone, Debug)]
pub struct PandaDomain {
    cfg: PandaConfig,
    scene: Scene,
    checker: CollisionChecker,
    start: [f64; DOF],
    goal: DVec3,
    heuristic: std::sync::Arc<VoxelHeuristic>,
}

impl PandaDomain {
    /// Validates everything and builds the domain (including the voxel heuristic, a few ms).
    ///
    /// Errors: a malformed scene or config ([`DomainError::InvalidConfig`]), a start outside the
    /// limits or in collision ([`DomainError::InvalidStart`]), a goal that is not finite or
    /// farther from the shoulder than the arm can reach ([`DomainError::InvalidGoal`]).
    pub fn new(
        scene: Scene,
        start: [f64; DOF],
        goal: [f64; 3],
        cfg: PandaConfig,
    ) -> Result<Self, DomainError> {
        scene
            .validate()
            .map_err(|e| DomainError::InvalidConfig(e.to_string()))?;
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(DomainError::InvalidConfig(format!(
                    "{name} must be finite and positive, got {v}"
                )))
            }
        };
        pos("max_step", cfg.max_step)?;
        pos("check_resolution", cfg.check_resolution)?;
        pos("key_resolution", cfg.key_resolution)?;
        pos("goal_tolerance", cfg.goal_tolerance)?;
        pos("cost_per_metre", cfg.cost_per_metre)?;
        pos("voxel", cfg.voxel)?;
        if !(cfg.voxel_inflation.is_finite() && cfg.voxel_inflation >= 0.0) {
            return Err(DomainError::InvalidConfig(format!(
                "voxel_inflation must be finite and non-negative, got {}",
                cfg.voxel_inflation
            )));
        }
        if !goal.iter().all(|v| v.is_finite()) {
            return Err(DomainError::InvalidGoal(format!(
                "goal {goal:?} is not finite"
            )));
        }
        let g = DVec3::from_array(goal);
        // Shoulder at (0, 0, 0.333); the Panda's reach from it is 0.855 m (Franka datasheet),
        // plus the TCP offset beyond the flange.
        let reach = 0.855 + kinematics::TCP_D;
        if (g - DVec3::new(0.0, 0.0, 0.333)).length() > reach + cfg.goal_tolerance {
            return Err(DomainError::InvalidGoal(format!(
                "goal {goal:?} is beyond the arm's reach ({reach:.3} m from the shoulder)"
            )));
        }
        let checker = CollisionChecker::new(&scene);
        let heuristic = std::sync::Arc::new(VoxelHeuristic::new(
            &scene,
            g,
            DVec3::new(-1.1, -1.1, -0.1),
            DVec3::new(1.1, 1.1, 1.4),
            cfg.voxel,
            cfg.voxel_inflation,
        ));
        let dom = PandaDomain {
            cfg,
            scene,
            checker,
            start,
            goal: g,
            heuristic,
        };
        dom.check_start(&start)?;
        Ok(dom)
    }

    /// The domain of a shelf instance with the default parameters.
    pub fn shelf(
        shelf: &shelf::ShelfConfig,
        instance: &shelf::ShelfInstance,
    ) -> Result<Self, DomainError> {
        PandaDomain::new(
            shelf.scene(),
            instance.start,
            instance.goal,
            PandaConfig::default(),
        )
    }

    /// The parameters.
    pub fn config(&self) -> &PandaConfig {
        &self.cfg
    }
    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    /// The collision checker.
    pub fn checker(&self) -> &CollisionChecker {
        &self.checker
    }
    /// The voxel BFS heuristic (shared).
    pub fn voxel_heuristic(&self) -> std::sync::Arc<VoxelHeuristic> {
        self.heuristic.clone()
    }
    /// The goal TCP position.
    pub fn goal_position(&self) -> DVec3 {
        self.goal
    }

    /// Whether the joint-space segment `a -> b` is valid (see the module docs): its
    /// configurations checked together ([`CollisionChecker::all_valid`]), the far end first
    /// (most likely to fail), then the interior coarse to fine ([`bisection_order`]).
    pub fn segment_valid(&self, a: &[f64; DOF], b: &[f64; DOF]) -> bool {
        let max = (0..DOF).map(|i| (b[i] - a[i]).abs()).fold(0.0, f64::max);
        let n = ((max / self.cfg.check_resolution).ceil() as usize).max(1);
        let mut qs = Vec::with_capacity(n);
        qs.push(*b);
        qs.extend(bisection_order(n).into_iter().map(|k| {
            let t = k as f64 / n as f64;
            std::array::from_fn(|i| a[i] + t * (b[i] - a[i]))
        }));
        self.checker.all_valid(&qs)
    }
}

/// The interior points `1..n` of `n` equal steps, coarse to fine: the middle, then the middles
/// of both halves, and so on (each exactly once).
pub fn bisection_order(n: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(n.saturating_sub(1));
    let mut spans = std::collections::VecDeque::from([(0, n)]);
    while let Some((lo, hi)) = spans.pop_front() {
        if hi - lo >= 2 {
            let mid = (lo + hi) / 2;
            out.push(mid);
            spans.push_back((lo, mid));
            spans.push_back((mid, hi));
        }
    }
    out
}

impl Domain for PandaDomain {
    type State = [f64; DOF];

    fn name(&self) -> &str {
        "panda-shelf"
    }

    fn start(&self) -> [f64; DOF] {
        self.start
    }

    fn check_start(&self, q: &[f64; DOF]) -> Result<(), DomainError> {
        if let Some(j) = first_limit_violation(q) {
            return Err(DomainError::InvalidStart(format!(
                "joint {} = {} is outside [{}, {}]",
                j + 1,
                q[j],
                Q_MIN[j],
                Q_MAX[j]
            )));
        }
        let c = self.checker.check(q);
        if let Some(contact) = c.contact {
            return Err(DomainError::InvalidStart(format!(
                "start configuration is in collision: {contact:?}"
            )));
        }
        Ok(())
    }

    fn observation_dim(&self) -> usize {
        OBSERVATION_DIM
    }

    fn observe(&self, q: &[f64; DOF], out: &mut Vec<f32>) {
        let tcp = tcp_position(q);
        let d = self.goal - tcp;
        out.clear();
        out.extend(q.iter().map(|v| *v as f32));
        out.extend(
            [
                tcp.x,
                tcp.y,
                tcp.z,
                self.goal.x,
                self.goal.y,
                self.goal.z,
                d.x,
                d.y,
                d.z,
            ]
            .map(|v| v as f32),
        );
    }

    fn action_dim(&self) -> usize {
        DOF
    }

    fn action_bounds(&self) -> ActionBounds {
        ActionBounds::unit(DOF)
    }

    fn evaluate(&self, q: &[f64; DOF], a: &[f32]) -> Transition<[f64; DOF]> {
        let invalid = Transition {
            next: *q,
            cost: 0.0,
            valid: false,
        };
        if a.len() != DOF || !a.iter().all(|v| v.is_finite()) {
            return invalid;
        }
        let next: [f64; DOF] =
            std::array::from_fn(|i| q[i] + (a[i] as f64).clamp(-1.0, 1.0) * self.cfg.max_step);
        if !self.segment_valid(q, &next) {
            return invalid;
        }
        let cost = (0..DOF)
            .map(|i| (next[i] - q[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        Transition {
            next,
            cost,
            valid: true,
        }
    }

    fn is_goal(&self, q: &[f64; DOF]) -> bool {
        (tcp_position(q) - self.goal).length() <= self.cfg.goal_tolerance
    }

    fn distance_to_goal(&self, q: &[f64; DOF]) -> f64 {
        ((tcp_position(q) - self.goal).length() - self.cfg.goal_tolerance).max(0.0)
    }

    fn state_key(&self, q: &[f64; DOF]) -> StateKey {
        StateKey::quantize(q, &[self.cfg.key_resolution; DOF])
    }

    fn state_to_vec(&self, q: &[f64; DOF]) -> Vec<f64> {
        q.to_vec()
    }

    fn goal(&self) -> Goal {
        Goal {
            kind: "tcp-position".into(),
            target: self.goal.to_array().to_vec(),
            tolerance: self.cfg.goal_tolerance,
        }
    }
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = Self::State>> {
        Some(self)
    }
}

impl MotionPrimitives for PandaDomain {
    /// 14 primitives: +1 and -1 on one joint (a step of `max_step` rad).
    fn primitives(&self) -> Vec<Vec<f32>> {
        (0..2 * DOF)
            .map(|p| {
                let mut a = vec![0.0f32; DOF];
                a[p / 2] = if p % 2 == 0 { 1.0 } else { -1.0 };
                a
            })
            .collect()
    }

    /// The voxel BFS distance from the TCP to the goal, minus the tolerance, in cost units.
    fn heuristic(&self, q: &[f64; DOF]) -> f64 {
        (self.heuristic.distance(tcp_position(q)) - self.cfg.goal_tolerance).max(0.0)
            * self.cfg.cost_per_metre
    }
}
