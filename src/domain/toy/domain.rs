//! The toy domain itself: a validated configuration, its transitions, goal, observation and
//! motion primitives.

use super::{point_segment_distance, ToyConfig, ToyState};
use crate::domain::{
    ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, Transition,
};
use std::collections::VecDeque;

/// A toy instance. Build it with [`ToyDomain::new`], which validates the configuration.
#[derive(Clone, Debug)]
pub struct ToyDomain {
    pub(super) cfg: ToyConfig,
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
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = Self::State>> {
        Some(self)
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
