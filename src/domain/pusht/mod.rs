//! PushT: push a T-shaped block to a target pose with a point pusher, on rapier2d physics.
//!
//! * State ([`PushTState`]): the pusher's position and the block's pose `(x, y, yaw)`: plain
//!   numbers. Every evaluation rebuilds the physics world from them (see [`physics`]), so a
//!   transition is a pure function of `(state, action)`, bit-identical across threads and runs.
//! * Action: 2-D in `[-1, 1]` (clamped), times `max_displacement` (0.02 m): the pusher's
//!   commanded displacement for one step (10 substeps of 10 ms: 10 Hz control).
//! * Valid: the pusher stays in the workspace and out of every obstacle along its path, and at
//!   the end nothing penetrates anything by more than `penetration_tolerance` (3 mm; the
//!   kinematic pusher could otherwise force the block into a wall or an obstacle).
//! * Cost per step: `1 + |displacement| / max_displacement` (between 1 and 2): a constant per
//!   step (time) plus the pusher's travel, in units of a full step.
//! * Goal: the block's T covers at least `success_overlap` (0.90) of the goal's T, measured by
//!   [`SuccessRule`]: the exact overlap (`exact`, the default) or ManiSkill PushT-v1's 64 x 64
//!   raster (`maniskill`, [`geometry::maniskill_intersection`]), so that a plan that ends
//!   solved is solved in ManiSkill's own eyes.
//! * State key: `(pusher x, pusher y, block x, block y, block yaw)` quantised by
//!   `key_resolution` (metres, 1 cm: half a push) and `yaw_resolution` (radians, 6 degrees;
//!   yaw taken modulo 2 pi). Measured, PACHS with the shipped models on the first 50
//!   random-goal test instances at 100k edges: 5 mm and 3 degrees (the lattice until
//!   2026-12-17) 34 solved, 2.5 mm and 1.5 degrees 16, 1 cm and 6 degrees 48, 2 cm and 12
//!   degrees 40: a finer lattice lets the search spend its edges on near-copies of states it
//!   has, a much coarser one merges states that need different pushes.
//! * Block frame: ManiSkill PushT-v1's (see [`geometry`]): at yaw 0 the stem points to +y.
//! * Observation (14 values; the contract with the models, layout version 2; version 1 had the
//!   T turned by half a turn, and its models are refused):
//!   `[pusher_x, pusher_y, block_x, block_y, cos(block_yaw), sin(block_yaw), goal_x, goal_y,
//!   cos(goal_yaw), sin(goal_yaw), rel_x, rel_y, cos(rel_yaw), sin(rel_yaw)]` where `rel` is the
//!   block's pose in the goal's frame. Obstacles are not observed.
//!
//! Variants ([`Variant`]): `fixed` (ManiSkill's goal), `random` (goal pose uniform over the
//! workspace, away from the walls), `obstacles` (the fixed goal with boxes and discs placed
//! between the block and the goal). [`instance`] draws one with a seed; [`test_set`] is the fixed
//! set of 100 per variant.

pub mod execution;
pub mod geometry;
pub mod physics;
pub mod problem;
pub mod proposer;

use super::{ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, Transition};
use geometry::{
    maniskill_intersection, overlap, t_polygons, t_signed_distance, wrap_angle, Pose2, RECTS,
};
use physics::{simulate, Obstacle2, PhysicsParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Version of the observation layout (2: ManiSkill's block frame; 1 had the T turned by half a
/// turn).
pub const OBSERVATION_VERSION: u32 = 2;
/// Length of the observation.
pub const OBSERVATION_DIM: usize = 14;
/// ManiSkill PushT-v1's fixed goal: origin at (-0.156, -0.1), yaw 5 pi / 3.
pub const FIXED_GOAL: Pose2 = Pose2::new(-0.156, -0.1, 5.0 * std::f64::consts::PI / 3.0);

/// A state: pusher position and block pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PushTState {
    /// Pusher position.
    pub pusher: [f64; 2],
    /// Block pose.
    pub block: Pose2,
}

/// Which task family.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// The fixed goal.
    Fixed,
    /// A random goal pose.
    Random,
    /// The fixed goal, with obstacles between block and goal.
    Obstacles,
}

impl Variant {
    /// Its name, as [`FromStr`](std::str::FromStr) reads it.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Fixed => "fixed",
            Variant::Random => "random",
            Variant::Obstacles => "obstacles",
        }
    }
}

impl std::str::FromStr for Variant {
    type Err = crate::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fixed" => Ok(Variant::Fixed),
            "random" => Ok(Variant::Random),
            "obstacles" => Ok(Variant::Obstacles),
            _ => Err(crate::util::UnknownName::new(
                "PushT variant",
                s,
                "fixed, random, obstacles",
            )),
        }
    }
}

/// How the goal test measures the block's cover of the goal T.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SuccessRule {
    /// The exact overlap area ([`geometry::overlap`]).
    #[default]
    Exact,
    /// ManiSkill PushT-v1's raster ([`geometry::maniskill_intersection`]).
    Maniskill,
}

impl std::str::FromStr for SuccessRule {
    type Err = crate::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "exact" => Ok(SuccessRule::Exact),
            "maniskill" => Ok(SuccessRule::Maniskill),
            _ => Err(crate::util::UnknownName::new(
                "success rule",
                s,
                "exact, maniskill",
            )),
        }
    }
}

/// Everything that defines a PushT problem (serde: load it from JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushTConfig {
    /// Workspace `[xmin, ymin, xmax, ymax]` (walls just outside).
    pub workspace: [f64; 4],
    /// Start state.
    pub start: PushTState,
    /// Goal pose.
    pub goal: Pose2,
    /// Fixed obstacles.
    pub obstacles: Vec<Obstacle2>,
    /// Pusher displacement of a unit action, metres.
    pub max_displacement: f64,
    /// Physics parameters.
    pub physics: PhysicsParams,
    /// Overlap needed for success.
    pub success_overlap: f64,
    /// How the overlap is measured for the goal test (`exact` or `maniskill`).
    pub success: SuccessRule,
    /// Largest penetration accepted at the end of an action, metres.
    pub penetration_tolerance: f64,
    /// State-key lattice for positions, metres (default 0.01; see the module docs).
    pub key_resolution: f64,
    /// State-key lattice for yaw, radians (default 2 pi / 60).
    pub yaw_resolution: f64,
    /// Rotation weight of the pose distance (metres per radian: the T's size).
    pub rotation_radius: f64,
}

impl Default for PushTConfig {
    fn default() -> Self {
        PushTConfig {
            workspace: [-0.46, -0.42, 0.16, 0.32],
            start: PushTState {
                pusher: [0.05, 0.2],
                block: Pose2::new(-0.156, 0.0, 0.0),
            },
            goal: FIXED_GOAL,
            obstacles: Vec::new(),
            max_displacement: 0.02,
            physics: PhysicsParams::default(),
            success_overlap: 0.9,
            success: SuccessRule::Exact,
            penetration_tolerance: 0.003,
            key_resolution: 0.01,
            yaw_resolution: std::f64::consts::TAU / 60.0,
            rotation_radius: 0.1,
        }
    }
}

/// A PushT problem instance. Build it with [`PushTDomain::new`], which validates it.
#[derive(Clone, Debug)]
pub struct PushTDomain {
    cfg: PushTConfig,
}

fn block_inside(ws: &[f64; 4], b: &Pose2, margin: f64) -> bool {
    t_polygons(b).iter().flatten().all(|c| {
        c[0] >= ws[0] + margin
            && c[0] <= ws[2] - margin
            && c[1] >= ws[1] + margin
            && c[1] <= ws[3] - margin
    })
}

/// The smallest signed distance from the obstacle to the block's T (sampled on the T's
/// outline every 5 mm and at its corners; negative means the T's outline enters the obstacle).
fn obstacle_to_t(o: &Obstacle2, b: &Pose2) -> f64 {
    let mut d = f64::INFINITY;
    for rect in t_polygons(b) {
        for i in 0..4 {
            let (p, q) = (rect[i], rect[(i + 1) % 4]);
            let n = 40;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                d = d.min(o.signed_distance([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]));
            }
        }
    }
    // An obstacle wholly inside the T.
    let c = match *o {
        Obstacle2::Box { center, .. } | Obstacle2::Disc { center, .. } => center,
    };
    if t_signed_distance(b, c) < 0.0 {
        d = d.min(-0.001);
    }
    d
}

/// Penetration depth (metres, `>= 0`; 0 when apart or touching) of two convex polygons, by the
/// separating-axis theorem: the smallest overlap of their projections over both polygons' edge
/// normals.
fn convex_penetration(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let mut depth = f64::INFINITY;
    for poly in [a, b] {
        let n = poly.len();
        for i in 0..n {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
            let len = (ex * ex + ey * ey).sqrt();
            if len == 0.0 {
                continue;
            }
            let axis = [-ey / len, ex / len];
            let proj = |poly: &[[f64; 2]]| {
                poly.iter()
                    .map(|c| c[0] * axis[0] + c[1] * axis[1])
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(v), hi.max(v))
                    })
            };
            let ((alo, ahi), (blo, bhi)) = (proj(a), proj(b));
            let overlap = ahi.min(bhi) - alo.max(blo);
            if overlap <= 0.0 {
                return 0.0;
            }
            depth = depth.min(overlap);
        }
    }
    if depth.is_finite() {
        depth
    } else {
        0.0
    }
}

/// How deep (metres, `>= 0`) the obstacle reaches into the block's T: the largest penetration
/// depth over the T's two rectangles (exact for each rectangle: SAT for a box, the disc's
/// radius minus its centre's signed distance for a disc).
pub fn obstacle_penetration(o: &Obstacle2, b: &Pose2) -> f64 {
    match *o {
        Obstacle2::Disc { center, radius } => RECTS
            .iter()
            .map(|(c, h)| {
                let l = b.inverse_apply(center);
                let q = [(l[0] - c[0]).abs() - h[0], (l[1] - c[1]).abs() - h[1]];
                let sd = (q[0].max(0.0).powi(2) + q[1].max(0.0).powi(2)).sqrt()
                    + q[0].max(q[1]).min(0.0);
                (radius - sd).max(0.0)
            })
            .fold(0.0, f64::max),
        Obstacle2::Box { center, half, yaw } => {
            let obox =
                geometry::rect_corners(&Pose2::new(center[0], center[1], yaw), [0.0; 2], half);
            t_polygons(b)
                .iter()
                .map(|r| convex_penetration(r, &obox))
                .fold(0.0, f64::max)
        }
    }
}

/// How far (metres, `>= 0`) the block's T reaches beyond the workspace walls (exact: the
/// deepest corner).
pub fn wall_penetration(ws: &[f64; 4], b: &Pose2) -> f64 {
    t_polygons(b)
        .iter()
        .flatten()
        .map(|c| {
            (ws[0] - c[0])
                .max(c[0] - ws[2])
                .max(ws[1] - c[1])
                .max(c[1] - ws[3])
        })
        .fold(0.0, f64::max)
}

/// What makes a PushT state invalid, by [`PushTDomain::violation`], the domain's one validity
/// rule.
#[derive(Clone, Debug, PartialEq)]
pub enum Violation {
    /// A coordinate is NaN or infinite.
    NotFinite,
    /// The block reaches this far (metres) beyond the workspace walls.
    BlockInWall(f64),
    /// The block reaches this far (metres) into obstacle `.0`.
    BlockInObstacle(usize, f64),
    /// The pusher disc leaves the workspace or enters an obstacle.
    PusherBlocked,
    /// The pusher disc reaches this far (metres) into the block.
    PusherInBlock(f64),
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Violation::NotFinite => write!(f, "a coordinate is not finite"),
            Violation::BlockInWall(d) => {
                write!(f, "the block reaches {:.2} mm into a wall", d * 1e3)
            }
            Violation::BlockInObstacle(i, d) => {
                write!(f, "the block reaches {:.2} mm into obstacle {i}", d * 1e3)
            }
            Violation::PusherBlocked => {
                write!(
                    f,
                    "the pusher is outside the workspace or inside an obstacle"
                )
            }
            Violation::PusherInBlock(d) => {
                write!(f, "the pusher is inside the block by {:.2} mm", d * 1e3)
            }
        }
    }
}

impl PushTDomain {
    /// Validates `cfg` and builds the domain.
    ///
    /// Errors: non-finite or non-positive parameters, a malformed obstacle
    /// ([`DomainError::InvalidConfig`]); a start whose block leaves the workspace or overlaps an
    /// obstacle, or whose pusher is inside the block, an obstacle or a wall
    /// ([`DomainError::InvalidStart`]); a goal T that does not fit the workspace
    /// ([`DomainError::InvalidGoal`]).
    pub fn new(cfg: PushTConfig) -> Result<Self, DomainError> {
        let bad = |m: String| Err(DomainError::InvalidConfig(m));
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(DomainError::InvalidConfig(format!(
                    "{name} must be finite and positive, got {v}"
                )))
            }
        };
        let ws = cfg.workspace;
        if !ws.iter().all(|v| v.is_finite()) || ws[2] - ws[0] < 0.3 || ws[3] - ws[1] < 0.3 {
            return bad(format!(
                "workspace {ws:?} must be finite and at least 0.3 m on each side"
            ));
        }
        pos("max_displacement", cfg.max_displacement)?;
        pos("penetration_tolerance", cfg.penetration_tolerance)?;
        pos("key_resolution", cfg.key_resolution)?;
        pos("yaw_resolution", cfg.yaw_resolution)?;
        pos("rotation_radius", cfg.rotation_radius)?;
        pos("physics.dt", cfg.physics.dt)?;
        pos("physics.pusher_radius", cfg.physics.pusher_radius)?;
        if !(cfg.physics.friction.is_finite()
            && cfg.physics.friction >= 0.0
            && cfg.physics.contact_margin.is_finite()
            && cfg.physics.contact_margin >= 0.0)
        {
            return bad(
                "physics.friction and physics.contact_margin must be finite and non-negative"
                    .into(),
            );
        }
        if cfg.physics.substeps == 0 {
            return bad("physics.substeps must be at least 1".into());
        }
        if !(cfg.success_overlap > 0.0 && cfg.success_overlap <= 1.0) {
            return bad(format!(
                "success_overlap must be in (0, 1], got {}",
                cfg.success_overlap
            ));
        }
        for (i, o) in cfg.obstacles.iter().enumerate() {
            let ok = match *o {
                Obstacle2::Box { center, half, yaw } => {
                    center.iter().chain(&half).all(|v| v.is_finite())
                        && half.iter().all(|h| *h > 0.0)
                        && yaw.is_finite()
                }
                Obstacle2::Disc { center, radius } => {
                    center.iter().all(|v| v.is_finite()) && radius.is_finite() && radius > 0.0
                }
            };
            if !ok {
                return bad(format!("obstacle {i} is malformed: {o:?}"));
            }
        }
        let g = cfg.goal;
        if ![g.x, g.y, g.yaw].iter().all(|v| v.is_finite()) || !block_inside(&ws, &g, 0.0) {
            return Err(DomainError::InvalidGoal(format!(
                "goal pose {g:?} does not fit in the workspace {ws:?}"
            )));
        }
        let dom = PushTDomain { cfg };
        dom.check_start(&dom.cfg.start)?;
        Ok(dom)
    }

    /// The configuration.
    pub fn config(&self) -> &PushTConfig {
        &self.cfg
    }

    /// The overlap of the block's T at `s` with the goal's T, measured by the problem's
    /// [`SuccessRule`] (what the goal test compares with `success_overlap`).
    pub fn overlap(&self, s: &PushTState) -> f64 {
        match self.cfg.success {
            SuccessRule::Exact => overlap(&s.block, &self.cfg.goal),
            SuccessRule::Maniskill => maniskill_intersection(&s.block, &self.cfg.goal),
        }
    }

    /// Pose distance of the block to the goal: position error plus `rotation_radius` times the
    /// yaw error.
    pub fn pose_distance(&self, b: &Pose2) -> f64 {
        let g = self.cfg.goal;
        ((b.x - g.x).powi(2) + (b.y - g.y).powi(2)).sqrt()
            + self.cfg.rotation_radius * wrap_angle(b.yaw - g.yaw).abs()
    }

    /// Whether the pusher disc at `p` is inside the workspace and clear of every obstacle.
    pub fn pusher_free(&self, p: [f64; 2]) -> bool {
        let r = self.cfg.physics.pusher_radius;
        let ws = self.cfg.workspace;
        p[0].is_finite()
            && p[1].is_finite()
            && p[0] >= ws[0] + r
            && p[0] <= ws[2] - r
            && p[1] >= ws[1] + r
            && p[1] <= ws[3] - r
            && self.cfg.obstacles.iter().all(|o| o.signed_distance(p) >= r)
    }

    /// The domain's one validity rule, for starts ([`Domain::check_start`]), edges
    /// ([`Domain::evaluate`]'s successors) and the execution worlds alike: every coordinate
    /// finite; the block at most `penetration_tolerance` beyond a wall and into any obstacle;
    /// the pusher disc inside the workspace and clear of every obstacle (it is kinematic:
    /// nothing pushes it back), and at most `penetration_tolerance` into the block. `None`:
    /// valid. So every state of a plan, and every state an execution world reports, can start
    /// a search.
    pub fn violation(&self, s: &PushTState) -> Option<Violation> {
        let b = s.block;
        if ![b.x, b.y, b.yaw, s.pusher[0], s.pusher[1]]
            .iter()
            .all(|v| v.is_finite())
        {
            return Some(Violation::NotFinite);
        }
        let tol = self.cfg.penetration_tolerance;
        let wall = wall_penetration(&self.cfg.workspace, &b);
        if wall > tol {
            return Some(Violation::BlockInWall(wall));
        }
        for (i, o) in self.cfg.obstacles.iter().enumerate() {
            let d = obstacle_penetration(o, &b);
            if d > tol {
                return Some(Violation::BlockInObstacle(i, d));
            }
        }
        if !self.pusher_free(s.pusher) {
            return Some(Violation::PusherBlocked);
        }
        let into = self.cfg.physics.pusher_radius - t_signed_distance(&b, s.pusher);
        if into > tol {
            return Some(Violation::PusherInBlock(into));
        }
        None
    }
}

impl Domain for PushTDomain {
    type State = PushTState;

    fn name(&self) -> &str {
        "pusht"
    }

    fn start(&self) -> PushTState {
        self.cfg.start
    }

    fn check_start(&self, s: &PushTState) -> Result<(), DomainError> {
        // The one validity rule (see `violation`): a state an edge reaches, or an execution
        // world reports, can start a search.
        match self.violation(s) {
            None => Ok(()),
            Some(v) => Err(DomainError::InvalidStart(format!("start {s:?}: {v}"))),
        }
    }

    fn observation_dim(&self) -> usize {
        OBSERVATION_DIM
    }

    fn observe(&self, s: &PushTState, out: &mut Vec<f32>) {
        let (b, g) = (s.block, self.cfg.goal);
        let rel = g.relative(&b);
        out.clear();
        out.extend(
            [
                s.pusher[0],
                s.pusher[1],
                b.x,
                b.y,
                b.yaw.cos(),
                b.yaw.sin(),
                g.x,
                g.y,
                g.yaw.cos(),
                g.yaw.sin(),
                rel.x,
                rel.y,
                rel.yaw.cos(),
                rel.yaw.sin(),
            ]
            .map(|v| v as f32),
        );
    }

    fn action_dim(&self) -> usize {
        2
    }

    fn action_bounds(&self) -> ActionBounds {
        ActionBounds::unit(2)
    }

    fn evaluate(&self, s: &PushTState, a: &[f32]) -> Transition<PushTState> {
        let invalid = Transition {
            next: *s,
            cost: 0.0,
            valid: false,
        };
        if a.len() != 2 || !a.iter().all(|v| v.is_finite()) {
            return invalid;
        }
        let m = self.cfg.max_displacement;
        let d = [
            (a[0] as f64).clamp(-1.0, 1.0) * m,
            (a[1] as f64).clamp(-1.0, 1.0) * m,
        ];
        // The pusher's path must stay in the workspace and out of the obstacles (checked every
        // 2 mm: kinematic bodies get no contact from fixed ones).
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let n = ((len / 0.002).ceil() as usize).max(1);
        for k in 1..=n {
            let t = k as f64 / n as f64;
            if !self.pusher_free([s.pusher[0] + t * d[0], s.pusher[1] + t * d[1]]) {
                return invalid;
            }
        }
        let r = simulate(
            &self.cfg.physics,
            self.cfg.workspace,
            &self.cfg.obstacles,
            s.block,
            s.pusher,
            d,
        );
        if r.max_penetration > self.cfg.penetration_tolerance
            || ![r.block.x, r.block.y, r.block.yaw]
                .iter()
                .all(|v| v.is_finite())
        {
            return invalid;
        }
        let next = PushTState {
            pusher: r.pusher,
            block: Pose2 {
                yaw: wrap_angle(r.block.yaw),
                ..r.block
            },
        };
        // The successor must satisfy the one validity rule too (rapier's contact depths above
        // are the physics' own; the rule is what starts and execution are held to).
        if self.violation(&next).is_some() {
            return invalid;
        }
        Transition {
            next,
            cost: 1.0 + len / m,
            valid: true,
        }
    }

    fn is_goal(&self, s: &PushTState) -> bool {
        self.overlap(s) >= self.cfg.success_overlap
    }

    fn distance_to_goal(&self, s: &PushTState) -> f64 {
        if self.is_goal(s) {
            0.0
        } else {
            self.pose_distance(&s.block).max(1e-9)
        }
    }

    fn state_key(&self, s: &PushTState) -> StateKey {
        let (r, y) = (self.cfg.key_resolution, self.cfg.yaw_resolution);
        let yaw = s.block.yaw.rem_euclid(std::f64::consts::TAU);
        StateKey::quantize(
            &[s.pusher[0], s.pusher[1], s.block.x, s.block.y, yaw],
            &[r, r, r, r, y],
        )
    }

    fn state_to_vec(&self, s: &PushTState) -> Vec<f64> {
        vec![s.pusher[0], s.pusher[1], s.block.x, s.block.y, s.block.yaw]
    }

    fn goal(&self) -> Goal {
        Goal {
            kind: "block-pose".into(),
            target: vec![self.cfg.goal.x, self.cfg.goal.y, self.cfg.goal.yaw],
            tolerance: self.cfg.success_overlap,
        }
    }
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = Self::State>> {
        Some(self)
    }
}

impl MotionPrimitives for PushTDomain {
    /// Eight full-length pusher moves: the axis directions and the diagonals.
    fn primitives(&self) -> Vec<Vec<f32>> {
        let d = std::f32::consts::FRAC_1_SQRT_2;
        vec![
            vec![1.0, 0.0],
            vec![-1.0, 0.0],
            vec![0.0, 1.0],
            vec![0.0, -1.0],
            vec![d, d],
            vec![d, -d],
            vec![-d, d],
            vec![-d, -d],
        ]
    }

    /// Pose distance to the goal plus the pusher's distance to the block, in steps
    /// (`max_displacement`), the pose term weighted 2 (moving the block costs pushing).
    fn heuristic(&self, s: &PushTState) -> f64 {
        if self.is_goal(s) {
            return 0.0;
        }
        let m = self.cfg.max_displacement;
        let to_block =
            (t_signed_distance(&s.block, s.pusher) - self.cfg.physics.pusher_radius).max(0.0);
        2.0 * self.pose_distance(&s.block) / m + to_block / m
    }
}

/// How far from the block (metres, between the T and the pusher disc) the pusher starts.
pub const PUSHER_START_CLEARANCE: f64 = 0.05;

/// Draws instance `id` of `variant` (deterministic in both).
///
/// The block starts at the fixed goal's position plus x in [-0.1, 0.1], y in [-0.1, 0.2], yaw
/// uniform (ManiSkill's distribution), redrawn until it fits in the workspace; the pusher starts
/// uniformly in the workspace at least [`PUSHER_START_CLEARANCE`] from the block. `random`
/// draws the goal uniformly over the workspace (its T inside, 2 cm from the walls); `obstacles`
/// places 1 to 3 boxes or discs around the segment from the block to the goal, keeping clear of
/// the start and of the goal T.
pub fn instance(variant: Variant, id: u64) -> PushTConfig {
    let tag = match variant {
        Variant::Fixed => 0x1,
        Variant::Random => 0x2,
        Variant::Obstacles => 0x3,
    };
    let mut rng = ChaCha8Rng::seed_from_u64((tag << 56) ^ id.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let base = PushTConfig::default();
    let ws = base.workspace;
    loop {
        let block = Pose2::new(
            FIXED_GOAL.x + rng.random_range(-0.1..0.1),
            FIXED_GOAL.y + rng.random_range(-0.1..0.2),
            rng.random_range(0.0..std::f64::consts::TAU),
        );
        if !block_inside(&ws, &block, 0.01) {
            continue;
        }
        let goal = match variant {
            Variant::Random => loop {
                let g = Pose2::new(
                    rng.random_range(ws[0]..ws[2]),
                    rng.random_range(ws[1]..ws[3]),
                    rng.random_range(0.0..std::f64::consts::TAU),
                );
                if block_inside(&ws, &g, 0.02) {
                    break g;
                }
            },
            _ => FIXED_GOAL,
        };
        let pusher = loop {
            let p = [
                rng.random_range(ws[0] + 0.02..ws[2] - 0.02),
                rng.random_range(ws[1] + 0.02..ws[3] - 0.02),
            ];
            if t_signed_distance(&block, p) > PUSHER_START_CLEARANCE + base.physics.pusher_radius {
                break p;
            }
        };
        let mut obstacles = Vec::new();
        if variant == Variant::Obstacles {
            let n = rng.random_range(1..=3);
            let mut tries = 0;
            while obstacles.len() < n && tries < 200 {
                tries += 1;
                let t = rng.random_range(0.3..0.7);
                let (dx, dy) = (goal.x - block.x, goal.y - block.y);
                let len = (dx * dx + dy * dy).sqrt().max(1e-9);
                let side = rng.random_range(-0.08..0.08);
                let center = [
                    block.x + t * dx - dy / len * side,
                    block.y + t * dy + dx / len * side,
                ];
                let o = if rng.random_bool(0.5) {
                    Obstacle2::Disc {
                        center,
                        radius: rng.random_range(0.015..0.035),
                    }
                } else {
                    Obstacle2::Box {
                        center,
                        half: [rng.random_range(0.01..0.03), rng.random_range(0.01..0.04)],
                        yaw: rng.random_range(0.0..std::f64::consts::PI),
                    }
                };
                let clear_start = obstacle_to_t(&o, &block) > 0.02;
                let clear_goal = obstacle_to_t(&o, &goal) > 0.01;
                let clear_pusher = o.signed_distance(pusher) > base.physics.pusher_radius + 0.01;
                let center_inside = center[0] > ws[0] + 0.03
                    && center[0] < ws[2] - 0.03
                    && center[1] > ws[1] + 0.03
                    && center[1] < ws[3] - 0.03;
                if clear_start && clear_goal && clear_pusher && center_inside {
                    obstacles.push(o);
                }
            }
            if obstacles.is_empty() {
                continue;
            }
        }
        let cfg = PushTConfig {
            start: PushTState { pusher, block },
            goal,
            obstacles,
            ..base.clone()
        };
        if PushTDomain::new(cfg.clone()).is_ok() {
            return cfg;
        }
    }
}

/// The fixed test set of a variant: instances 0..n (every experiment uses n = 100).
pub fn test_set(variant: Variant, n: u64) -> Vec<PushTConfig> {
    (0..n).map(|id| instance(variant, id)).collect()
}
