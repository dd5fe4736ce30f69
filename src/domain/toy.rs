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

use super::{
    ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, SyntheticWork, Transition,
};
use crate::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// A disc obstacle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Disc {
    /// Centre x.
    pub x: f64,
    /// Centre y.
    pub y: f64,
    /// Radius (positive).
    pub r: f64,
}

/// A state of the toy domain: a position.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToyState {
    /// x coordinate.
    pub x: f64,
    /// y coordinate.
    pub y: f64,
}

/// Configuration of a toy instance (serde: load it from JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ToyConfig {
    /// Width of the box.
    pub width: f64,
    /// Height of the box.
    pub height: f64,
    /// Disc obstacles.
    pub obstacles: Vec<Disc>,
    /// Start position.
    pub start: [f64; 2],
    /// Goal centre.
    pub goal: [f64; 2],
    /// Goal tolerance (radius).
    pub goal_radius: f64,
    /// Step length of a unit action coordinate.
    pub max_step: f64,
    /// Lattice cell size of the state key.
    pub key_resolution: f64,
    /// Extra CPU work per evaluated edge.
    pub work: SyntheticWork,
}

impl Default for ToyConfig {
    fn default() -> Self {
        ToyConfig {
            width: 10.0,
            height: 10.0,
            obstacles: Vec::new(),
            start: [1.0, 1.0],
            goal: [9.0, 9.0],
            goal_radius: 0.3,
            max_step: 0.5,
            key_resolution: 0.2,
            work: SyntheticWork::NONE,
        }
    }
}

impl ToyConfig {
    /// An empty box: start `(1, 1)`, goal `(9, 9)`.
    pub fn open_field() -> Self {
        ToyConfig::default()
    }

    /// A wall of overlapping discs across `x = 5` from the bottom up to `y = 7.5`, leaving a gap
    /// at the top. Start `(1, 2)`, goal `(9, 2)`: the straight line is blocked, the detour is
    /// free. Greedy goal-directed motion gets stuck at the wall.
    pub fn wall_with_gap() -> Self {
        let mut obstacles = Vec::new();
        let mut y = 0.0;
        while y <= 7.5 {
            obstacles.push(Disc { x: 5.0, y, r: 0.4 });
            y += 0.5;
        }
        ToyConfig {
            obstacles,
            start: [1.0, 2.0],
            goal: [9.0, 2.0],
            ..ToyConfig::default()
        }
    }

    /// A U-shaped trap of discs opening away from the goal, between start and goal: the
    /// classic local minimum of greedy descent. Start `(2, 5)`, goal `(9, 5)`.
    pub fn u_trap() -> Self {
        let mut obstacles = Vec::new();
        // the back of the U at x = 5, y in [2.5, 7.5]
        let mut y = 2.5;
        while y <= 7.5 + 1e-9 {
            obstacles.push(Disc { x: 5.0, y, r: 0.35 });
            y += 0.5;
        }
        // the arms from x = 3 to x = 5 at y = 2.5 and y = 7.5
        let mut x = 3.0;
        while x < 5.0 {
            obstacles.push(Disc { x, y: 2.5, r: 0.35 });
            obstacles.push(Disc { x, y: 7.5, r: 0.35 });
            x += 0.5;
        }
        ToyConfig {
            obstacles,
            start: [4.0, 5.0],
            goal: [9.0, 5.0],
            ..ToyConfig::default()
        }
    }

    /// A random U-shaped trap of discs with the start inside it and the goal behind its back:
    /// the family of [`ToyConfig::u_trap`], with the trap's position, width and depth drawn
    /// from `seed`. The way out is back past the arms' open ends.
    pub fn trap(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (back_x, cy) = (rng.random_range(4.5..6.5), rng.random_range(3.5..6.5));
        let half = rng.random_range(1.2..2.5);
        let depth = rng.random_range(1.5..3.0);
        let mut obstacles = Vec::new();
        let mut y = cy - half;
        while y <= cy + half + 1e-9 {
            obstacles.push(Disc {
                x: back_x,
                y,
                r: 0.35,
            });
            y += 0.5;
        }
        let mut x = back_x - depth;
        while x < back_x {
            obstacles.push(Disc {
                x,
                y: cy - half,
                r: 0.35,
            });
            obstacles.push(Disc {
                x,
                y: cy + half,
                r: 0.35,
            });
            x += 0.5;
        }
        let start = [
            back_x - depth * 0.5,
            cy + rng.random_range(-0.4..0.4) * half,
        ];
        let goal = [rng.random_range(8.0..9.5), rng.random_range(1.0..9.0)];
        ToyConfig {
            obstacles,
            start,
            goal,
            ..ToyConfig::default()
        }
    }

    /// The goal enclosed by a ring of overlapping discs: no path exists.
    pub fn enclosed_goal() -> Self {
        let (cx, cy, ring) = (7.0, 7.0, 1.5);
        let n = 24;
        let obstacles = (0..n)
            .map(|i| {
                let t = i as f64 / n as f64 * std::f64::consts::TAU;
                Disc {
                    x: cx + ring * t.cos(),
                    y: cy + ring * t.sin(),
                    r: 0.35,
                }
            })
            .collect();
        ToyConfig {
            obstacles,
            start: [1.0, 1.0],
            goal: [cx, cy],
            ..ToyConfig::default()
        }
    }

    /// Random discs that keep a clearance of `0.3 + r` from the straight start-goal segment, so
    /// the straight line is a known free path. Deterministic in `seed`.
    pub fn easy(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut cfg = ToyConfig {
            start: [rng.random_range(0.5..2.5), rng.random_range(0.5..9.5)],
            goal: [rng.random_range(7.5..9.5), rng.random_range(0.5..9.5)],
            ..ToyConfig::default()
        };
        let (s, g) = (cfg.start, cfg.goal);
        while cfg.obstacles.len() < 12 {
            let d = Disc {
                x: rng.random_range(0.0..10.0),
                y: rng.random_range(0.0..10.0),
                r: rng.random_range(0.2..0.8),
            };
            if point_segment_distance([d.x, d.y], s, g) > d.r + 0.3 {
                cfg.obstacles.push(d);
            }
        }
        cfg
    }

    /// Random clutter: `n` discs, start on the left, goal on the right, drawn until the instance
    /// has a free path (checked by [`ToyDomain::has_free_path`]). Deterministic in `seed`.
    pub fn cluttered(seed: u64, n: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        loop {
            let mut cfg = ToyConfig {
                start: [rng.random_range(0.5..2.0), rng.random_range(0.5..9.5)],
                goal: [rng.random_range(8.0..9.5), rng.random_range(0.5..9.5)],
                ..ToyConfig::default()
            };
            while cfg.obstacles.len() < n {
                let d = Disc {
                    x: rng.random_range(2.0..8.0),
                    y: rng.random_range(0.0..10.0),
                    r: rng.random_range(0.3..1.0),
                };
                let clear =
                    |p: [f64; 2]| ((p[0] - d.x).powi(2) + (p[1] - d.y).powi(2)).sqrt() > d.r + 0.5;
                if clear(cfg.start) && clear(cfg.goal) {
                    cfg.obstacles.push(d);
                }
            }
            if let Ok(dom) = ToyDomain::new(cfg.clone()) {
                if dom.has_free_path(0.25) {
                    return cfg;
                }
            }
        }
    }
}

/// Distance from point `p` to the segment `a`-`b`.
pub fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (abx, aby) = (b[0] - a[0], b[1] - a[1]);
    let (apx, apy) = (p[0] - a[0], p[1] - a[1]);
    let len2 = abx * abx + aby * aby;
    let t = if len2 > 0.0 {
        ((apx * abx + apy * aby) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (dx, dy) = (apx - t * abx, apy - t * aby);
    (dx * dx + dy * dy).sqrt()
}

/// A toy instance. Build it with [`ToyDomain::new`], which validates the configuration.
#[derive(Clone, Debug)]
pub struct ToyDomain {
    cfg: ToyConfig,
}

impl ToyDomain {
    /// Validates `cfg` and builds the domain.
    ///
    /// Errors: non-finite or non-positive sizes, an obstacle with a non-positive radius, a goal
    /// centre outside the box or inside an obstacle ([`DomainError::InvalidGoal`]), a start
    /// outside the box or in collision ([`DomainError::InvalidStart`]).
    pub fn new(cfg: ToyConfig) -> Result<Self, DomainError> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(DomainError::InvalidConfig(format!(
                    "{name} must be finite and positive, got {v}"
                )))
            }
        };
        pos("width", cfg.width)?;
        pos("height", cfg.height)?;
        pos("goal_radius", cfg.goal_radius)?;
        pos("max_step", cfg.max_step)?;
        pos("key_resolution", cfg.key_resolution)?;
        for (i, d) in cfg.obstacles.iter().enumerate() {
            if !(d.x.is_finite() && d.y.is_finite() && d.r.is_finite() && d.r > 0.0) {
                return Err(DomainError::InvalidConfig(format!(
                    "obstacle {i} is malformed: {d:?}"
                )));
            }
        }
        let dom = ToyDomain { cfg };
        let g = dom.cfg.goal;
        if !dom.inside_box(g[0], g[1]) {
            return Err(DomainError::InvalidGoal(format!(
                "goal ({}, {}) is outside the box",
                g[0], g[1]
            )));
        }
        if let Some(i) = dom.colliding_disc(g[0], g[1]) {
            return Err(DomainError::InvalidGoal(format!(
                "goal ({}, {}) is inside obstacle {i}",
                g[0], g[1]
            )));
        }
        dom.check_start(&dom.start())?;
        Ok(dom)
    }

    /// The configuration.
    pub fn config(&self) -> &ToyConfig {
        &self.cfg
    }

    fn inside_box(&self, x: f64, y: f64) -> bool {
        x.is_finite()
            && y.is_finite()
            && (0.0..=self.cfg.width).contains(&x)
            && (0.0..=self.cfg.height).contains(&y)
    }

    fn colliding_disc(&self, x: f64, y: f64) -> Option<usize> {
        self.cfg
            .obstacles
            .iter()
            .position(|d| ((x - d.x).powi(2) + (y - d.y).powi(2)).sqrt() <= d.r)
    }

    /// Whether the straight segment `a`-`b` is inside the box and touches no disc.
    pub fn segment_free(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        self.inside_box(a[0], a[1])
            && self.inside_box(b[0], b[1])
            && self
                .cfg
                .obstacles
                .iter()
                .all(|d| point_segment_distance([d.x, d.y], a, b) > d.r)
    }

    /// Whether a collision-free path from start to goal exists on an 8-connected lattice of
    /// spacing `cell` (breadth-first search; every lattice edge is checked exactly). A `true`
    /// answer is a proof that a free path exists; `false` may miss paths narrower than `cell`.
    pub fn has_free_path(&self, cell: f64) -> bool {
        let nx = (self.cfg.width / cell).floor() as i64 + 1;
        let ny = (self.cfg.height / cell).floor() as i64 + 1;
        let p = |i: i64, j: i64| [i as f64 * cell, j as f64 * cell];
        let idx = |i: i64, j: i64| (i * ny + j) as usize;
        let mut seen = vec![false; (nx * ny) as usize];
        let mut queue = VecDeque::new();
        let (s, g) = (self.cfg.start, self.cfg.goal);
        for i in 0..nx {
            for j in 0..ny {
                if self.segment_free(s, p(i, j))
                    && ((p(i, j)[0] - s[0]).abs() <= cell && (p(i, j)[1] - s[1]).abs() <= cell)
                {
                    seen[idx(i, j)] = true;
                    queue.push_back((i, j));
                }
            }
        }
        while let Some((i, j)) = queue.pop_front() {
            let here = p(i, j);
            let dg = ((here[0] - g[0]).powi(2) + (here[1] - g[1]).powi(2)).sqrt();
            if dg <= self.cfg.goal_radius || (dg <= 1.5 * cell && self.segment_free(here, g)) {
                return true;
            }
            for di in -1..=1 {
                for dj in -1..=1 {
                    let (a, b) = (i + di, j + dj);
                    if (di, dj) == (0, 0) || a < 0 || b < 0 || a >= nx || b >= ny || seen[idx(a, b)]
                    {
                        continue;
                    }
                    if self.segment_free(here, p(a, b)) {
                        seen[idx(a, b)] = true;
                        queue.push_back((a, b));
                    }
                }
            }
        }
        false
    }
}

impl Domain for ToyDomain {
    type State = ToyState;

    fn name(&self) -> &str {
        "toy"
    }

    fn start(&self) -> ToyState {
        ToyState {
            x: self.cfg.start[0],
            y: self.cfg.start[1],
        }
    }

    fn check_start(&self, s: &ToyState) -> Result<(), DomainError> {
        if !self.inside_box(s.x, s.y) {
            return Err(DomainError::InvalidStart(format!(
                "({}, {}) is outside the box",
                s.x, s.y
            )));
        }
        if let Some(i) = self.colliding_disc(s.x, s.y) {
            return Err(DomainError::InvalidStart(format!(
                "({}, {}) collides with obstacle {i}",
                s.x, s.y
            )));
        }
        Ok(())
    }

    fn observation_dim(&self) -> usize {
        6
    }

    fn observe(&self, s: &ToyState, out: &mut Vec<f32>) {
        let g = self.cfg.goal;
        out.clear();
        out.extend_from_slice(&[
            s.x as f32,
            s.y as f32,
            g[0] as f32,
            g[1] as f32,
            (g[0] - s.x) as f32,
            (g[1] - s.y) as f32,
        ]);
    }

    fn action_dim(&self) -> usize {
        2
    }

    fn action_bounds(&self) -> ActionBounds {
        ActionBounds::unit(2)
    }

    fn evaluate(&self, s: &ToyState, a: &[f32]) -> Transition<ToyState> {
        let invalid = Transition {
            next: *s,
            cost: 0.0,
            valid: false,
        };
        if a.len() != 2 || !a.iter().all(|v| v.is_finite()) {
            return invalid;
        }
        let ax = (a[0] as f64).clamp(-1.0, 1.0) * self.cfg.max_step;
        let ay = (a[1] as f64).clamp(-1.0, 1.0) * self.cfg.max_step;
        let next = ToyState {
            x: s.x + ax,
            y: s.y + ay,
        };
        if self.cfg.work.iterations > 0 {
            self.cfg
                .work
                .run(next.x.to_bits() ^ next.y.to_bits().rotate_left(17));
        }
        if !self.segment_free([s.x, s.y], [next.x, next.y]) {
            return invalid;
        }
        Transition {
            next,
            cost: (ax * ax + ay * ay).sqrt(),
            valid: true,
        }
    }

    fn is_goal(&self, s: &ToyState) -> bool {
        self.distance_to_goal(s) <= 0.0
    }

    fn distance_to_goal(&self, s: &ToyState) -> f64 {
        let g = self.cfg.goal;
        (((s.x - g[0]).powi(2) + (s.y - g[1]).powi(2)).sqrt() - self.cfg.goal_radius).max(0.0)
    }

    fn state_key(&self, s: &ToyState) -> StateKey {
        let r = self.cfg.key_resolution;
        StateKey::quantize(&[s.x, s.y], &[r, r])
    }

    fn state_to_vec(&self, s: &ToyState) -> Vec<f64> {
        vec![s.x, s.y]
    }

    fn goal(&self) -> Goal {
        Goal {
            kind: "disc".into(),
            target: self.cfg.goal.to_vec(),
            tolerance: self.cfg.goal_radius,
        }
    }
}

impl MotionPrimitives for ToyDomain {
    /// Eight unit steps: the four axis directions and the four diagonals (normalised, so every
    /// primitive has length `max_step`).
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

    /// Euclidean distance to the goal disc (admissible: it ignores obstacles).
    fn heuristic(&self, s: &ToyState) -> f64 {
        self.distance_to_goal(s)
    }
}

/// The hand-made proposer of the toy domain (no network): noisy goal-directed actions.
///
/// It reads only the observation (`[x, y, gx, gy, dx, dy]`), so it is a proposer like any
/// network. The mean action heads straight for the goal centre (shortened to land on it when it
/// is less than a step away); samples rotate that direction by a Gaussian angle
/// (`angle_noise` radians), except a fraction `uniform_fraction` of them whose direction is
/// uniform (the exploration a high-entropy actor shows near obstacles), and scale it by a
/// uniform factor in `[min_magnitude, 1]`.
/// With [`ToyCritic::Euclidean`] (the default),
/// `Q(s, a) = |step| + max(0, |goal - (s + step)| - goal_radius)`: admissible, as it ignores
/// obstacles. With [`ToyCritic::DistanceField`], `Q(s, a) = |step| + D(s + step)` where `D` is a
/// shortest-path distance through the free space: the stand-in for a well-trained critic that
/// knows where the obstacles are.
#[derive(Clone, Debug)]
pub struct ToyProposer {
    /// Step length of a unit action (must match the domain's `max_step`).
    pub max_step: f64,
    /// Goal tolerance (must match the domain's `goal_radius`).
    pub goal_radius: f64,
    /// Standard deviation of the angle noise, radians.
    pub angle_noise: f64,
    /// Smallest magnitude factor of a sampled action.
    pub min_magnitude: f64,
    /// Fraction of samples with a uniformly random direction.
    pub uniform_fraction: f64,
    /// How `Q` is estimated.
    pub critic: ToyCritic,
}

/// How [`ToyProposer`] estimates the cost-to-go.
#[derive(Clone, Debug, Default)]
pub enum ToyCritic {
    /// Straight-line distance to the goal disc (admissible, obstacle-blind).
    #[default]
    Euclidean,
    /// Shortest-path distance through the free space (obstacle-aware).
    DistanceField(std::sync::Arc<DistanceField>),
}

/// Shortest-path distances to the goal disc through the free space of a toy instance, on an
/// 8-connected lattice (Dijkstra from the goal; every lattice edge is checked exactly against
/// the discs), divided by the lattice's worst-case stretch over straight lines
/// (`1.0824 = sqrt(4 - 2 sqrt 2)`) so that it stays close to a lower bound. Not a guaranteed
/// lower bound near obstacles: it plays a trained critic, which is not admissible either.
#[derive(Clone, Debug)]
pub struct DistanceField {
    domain: ToyDomain,
    cell: f64,
    nx: i64,
    ny: i64,
    dist: Vec<f64>,
}

const OCTILE_STRETCH: f64 = 1.082_392_200_292_394; // sqrt(4 - 2 sqrt 2)

impl DistanceField {
    /// Computes the field of `domain` on a lattice of spacing `cell` (> 0).
    pub fn new(domain: &ToyDomain, cell: f64) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            0.1
        };
        let nx = (domain.cfg.width / cell).floor() as i64 + 1;
        let ny = (domain.cfg.height / cell).floor() as i64 + 1;
        let n = (nx * ny) as usize;
        let mut dist = vec![f64::INFINITY; n];
        let idx = |i: i64, j: i64| (i * ny + j) as usize;
        let p = |i: i64, j: i64| [i as f64 * cell, j as f64 * cell];
        let g = domain.cfg.goal;
        let mut heap = std::collections::BinaryHeap::new();
        #[derive(PartialEq)]
        struct Item(f64, i64, i64);
        impl Eq for Item {}
        impl PartialOrd for Item {
            fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
                Some(self.cmp(o))
            }
        }
        impl Ord for Item {
            fn cmp(&self, o: &Self) -> std::cmp::Ordering {
                o.0.total_cmp(&self.0)
            }
        }
        let reach = domain.cfg.goal_radius + 2.0 * cell;
        for i in 0..nx {
            for j in 0..ny {
                let q = p(i, j);
                let d = ((q[0] - g[0]).powi(2) + (q[1] - g[1]).powi(2)).sqrt();
                if d <= reach && domain.segment_free(q, g) {
                    dist[idx(i, j)] = (d - domain.cfg.goal_radius).max(0.0);
                    heap.push(Item(dist[idx(i, j)], i, j));
                }
            }
        }
        while let Some(Item(d, i, j)) = heap.pop() {
            if d > dist[idx(i, j)] {
                continue;
            }
            for di in -1..=1i64 {
                for dj in -1..=1i64 {
                    let (a, b) = (i + di, j + dj);
                    if (di, dj) == (0, 0) || a < 0 || b < 0 || a >= nx || b >= ny {
                        continue;
                    }
                    let nd = d + cell * ((di * di + dj * dj) as f64).sqrt();
                    if nd < dist[idx(a, b)] && domain.segment_free(p(i, j), p(a, b)) {
                        dist[idx(a, b)] = nd;
                        heap.push(Item(nd, a, b));
                    }
                }
            }
        }
        DistanceField {
            domain: domain.clone(),
            cell,
            nx,
            ny,
            dist,
        }
    }

    /// The distance-to-goal estimate at point `q`: through the best lattice node within 1.5
    /// cells that `q` sees. Points that see none (inside an obstacle, outside the box) get the
    /// straight-line distance plus a penalty of twice the box's perimeter half.
    pub fn at(&self, q: [f64; 2]) -> f64 {
        let (ci, cj) = (
            (q[0] / self.cell).round() as i64,
            (q[1] / self.cell).round() as i64,
        );
        let mut best = f64::INFINITY;
        for i in (ci - 1)..=(ci + 1) {
            for j in (cj - 1)..=(cj + 1) {
                if i < 0 || j < 0 || i >= self.nx || j >= self.ny {
                    continue;
                }
                let d = self.dist[(i * self.ny + j) as usize];
                if !d.is_finite() {
                    continue;
                }
                let n = [i as f64 * self.cell, j as f64 * self.cell];
                let via = ((q[0] - n[0]).powi(2) + (q[1] - n[1]).powi(2)).sqrt() + d;
                if via < best && self.domain.segment_free(q, n) {
                    best = via;
                }
            }
        }
        let g = self.domain.cfg.goal;
        let straight = (((q[0] - g[0]).powi(2) + (q[1] - g[1]).powi(2)).sqrt()
            - self.domain.cfg.goal_radius)
            .max(0.0);
        if best.is_finite() {
            (best / OCTILE_STRETCH).max(straight)
        } else {
            straight + 2.0 * (self.domain.cfg.width + self.domain.cfg.height)
        }
    }
}

impl ToyProposer {
    /// A proposer matched to `domain`, with the default noise (0.6 rad, a third of the samples
    /// uniform in direction, magnitude in [0.5, 1]).
    pub fn for_domain(domain: &ToyDomain) -> Self {
        ToyProposer {
            max_step: domain.cfg.max_step,
            goal_radius: domain.cfg.goal_radius,
            angle_noise: 0.6,
            min_magnitude: 0.5,
            uniform_fraction: 1.0 / 3.0,
            critic: ToyCritic::Euclidean,
        }
    }

    /// Like [`ToyProposer::for_domain`], with the obstacle-aware [`DistanceField`] critic on a
    /// lattice of spacing `cell`.
    pub fn with_distance_field(domain: &ToyDomain, cell: f64) -> Self {
        ToyProposer {
            critic: ToyCritic::DistanceField(std::sync::Arc::new(DistanceField::new(domain, cell))),
            ..ToyProposer::for_domain(domain)
        }
    }

    /// `Q(s, a)` from an observation `o` (`[x, y, gx, gy, dx, dy]`).
    fn q_of(&self, o: &[f32], a: [f64; 2]) -> f64 {
        let (sx, sy) = (
            a[0].clamp(-1.0, 1.0) * self.max_step,
            a[1].clamp(-1.0, 1.0) * self.max_step,
        );
        let step = (sx * sx + sy * sy).sqrt();
        match &self.critic {
            ToyCritic::Euclidean => {
                let (dx, dy) = (o[4] as f64, o[5] as f64);
                let rest = ((dx - sx).powi(2) + (dy - sy).powi(2)).sqrt() - self.goal_radius;
                step + rest.max(0.0)
            }
            ToyCritic::DistanceField(field) => {
                step + field.at([o[0] as f64 + sx, o[1] as f64 + sy])
            }
        }
    }
}

impl Proposer for ToyProposer {
    fn name(&self) -> &str {
        "toy-hand"
    }

    fn observation_dim(&self) -> usize {
        6
    }

    fn action_dim(&self) -> usize {
        2
    }

    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let normal = Normal::new(0.0, self.angle_noise.max(0.0))
            .map_err(|e| PolicyError::Backend(format!("bad angle noise: {e}")))?;
        let mut actions = Vec::with_capacity(req.batch * req.k * 2);
        let mut q = Vec::with_capacity(req.batch * req.k);
        for i in 0..req.batch {
            let o = &req.observations[i * 6..(i + 1) * 6];
            let (dx, dy) = (o[4] as f64, o[5] as f64);
            let dist = (dx * dx + dy * dy).sqrt();
            let heading = dy.atan2(dx);
            let mean_mag = (dist / self.max_step).min(1.0);
            let mut rng = ChaCha8Rng::seed_from_u64(req.seeds[i]);
            for j in 0..req.k {
                let (t, m) = if j == 0 && req.include_mean {
                    (heading, mean_mag)
                } else {
                    let t = if rng.random::<f64>() < self.uniform_fraction {
                        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)
                    } else {
                        heading + normal.sample(&mut rng)
                    };
                    (
                        t,
                        rng.random_range(self.min_magnitude.clamp(0.0, 1.0)..=1.0)
                            * mean_mag.max(0.2),
                    )
                };
                let a = [m * t.cos(), m * t.sin()];
                actions.extend_from_slice(&[a[0] as f32, a[1] as f32]);
                q.push(self.q_of(o, a) as f32);
            }
        }
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: 2,
            actions,
            q,
        })
    }

    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        let mut out = Vec::with_capacity(batch * n);
        for i in 0..batch {
            let o = &observations[i * 6..(i + 1) * 6];
            for j in 0..n {
                let a = &actions[(i * n + j) * 2..(i * n + j) * 2 + 2];
                out.push(self.q_of(o, [a[0] as f64, a[1] as f64]) as f32);
            }
        }
        Ok(out)
    }
}
