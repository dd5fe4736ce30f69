//! A toy instance's configuration: the box, its disc obstacles, start and goal, and the named
//! and random instances (the wall, the U trap, random traps, clutter).

use super::ToyDomain;
use crate::domain::SyntheticWork;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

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
    /// A problem without a solution (the wall of [`ToyConfig::wall_with_gap`] closed) on a fine
    /// lattice, with `work` iterations of synthetic CPU work per edge: a search on it runs until
    /// its budget, its time limit or its cancellation (the reliability benches and tests use it).
    pub fn endless(work: u64) -> Self {
        let mut cfg = ToyConfig::wall_with_gap();
        let mut y = 8.0;
        while y <= 10.0 + 1e-9 {
            cfg.obstacles.push(Disc { x: 5.0, y, r: 0.4 });
            y += 0.5;
        }
        cfg.key_resolution = 0.01;
        cfg.work = SyntheticWork { iterations: work };
        cfg
    }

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
