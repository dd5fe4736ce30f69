//! The shelf task: a table, a shelf in front of the robot, goals inside the shelf's cells.
//!
//! Sizes follow the PACHS paper's shelf: 0.5 m deep, 1.0 m wide, 1.0 m tall, 4 poles of radius
//! 0.02 m and 3 horizontal boards (so 2 cells, one above the other). The robot base stands on the
//! table top (z = 0). The shelf's front face is at `x = front_x` (0.4 m by default), centred on
//! `y = center_y`, so that most of each cell's front half is within the arm's reach
//! (`cargo test --test core -- --nocapture reach` prints the fraction measured by IK).
//! Everything is a parameter, so other shelves are a config away.

use super::collision::CollisionChecker;
use super::kinematics::{clamp_to_limits, ik_position, DOF, NEUTRAL, Q_MAX, Q_MIN};
use super::scene::{Obstacle, Scene};
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Geometry of the shelf and the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ShelfConfig {
    /// x of the shelf's front face.
    pub front_x: f64,
    /// y of the shelf's centre.
    pub center_y: f64,
    /// z of the shelf's bottom (on the table: 0).
    pub base_z: f64,
    /// Depth (x), width (y), height (z).
    pub depth: f64,
    /// Width (y).
    pub width: f64,
    /// Height (z).
    pub height: f64,
    /// Radius of the 4 corner poles.
    pub pole_radius: f64,
    /// Number of horizontal boards (bottom and top included), at least 2.
    pub boards: usize,
    /// Thickness of a board.
    pub board_thickness: f64,
    /// Whether to add the table (a slab under z = 0).
    pub table: bool,
}

impl Default for ShelfConfig {
    fn default() -> Self {
        ShelfConfig {
            front_x: 0.4,
            center_y: 0.0,
            base_z: 0.0,
            depth: 0.5,
            width: 1.0,
            height: 1.0,
            pole_radius: 0.02,
            boards: 3,
            board_thickness: 0.02,
            table: true,
        }
    }
}

/// The inside of one cell, as an axis-aligned box `[lo, hi]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Lower corner.
    pub lo: [f64; 3],
    /// Upper corner.
    pub hi: [f64; 3],
}

impl ShelfConfig {
    /// z of board `i`'s centre.
    fn board_z(&self, i: usize) -> f64 {
        let t = self.board_thickness;
        self.base_z + t / 2.0 + (self.height - t) * i as f64 / (self.boards - 1) as f64
    }

    /// The scene: table, poles, boards (named).
    pub fn scene(&self) -> Scene {
        let mut obstacles = Vec::new();
        if self.table {
            obstacles.push(Obstacle::Box {
                size: [2.0, 2.4, 0.1],
                xyz: [0.4, 0.0, self.base_z - 0.05],
                rpy: [0.0; 3],
                name: Some("table".into()),
            });
        }
        let (x0, x1) = (
            self.front_x + self.pole_radius,
            self.front_x + self.depth - self.pole_radius,
        );
        let (y0, y1) = (
            self.center_y - self.width / 2.0 + self.pole_radius,
            self.center_y + self.width / 2.0 - self.pole_radius,
        );
        for (i, (x, y)) in [(x0, y0), (x0, y1), (x1, y0), (x1, y1)]
            .into_iter()
            .enumerate()
        {
            obstacles.push(Obstacle::Cylinder {
                radius: self.pole_radius,
                height: self.height,
                xyz: [x, y, self.base_z + self.height / 2.0],
                rpy: [0.0; 3],
                name: Some(format!("shelf pole {i}")),
            });
        }
        for i in 0..self.boards.max(2) {
            obstacles.push(Obstacle::Box {
                size: [self.depth, self.width, self.board_thickness],
                xyz: [
                    self.front_x + self.depth / 2.0,
                    self.center_y,
                    self.board_z(i),
                ],
                rpy: [0.0; 3],
                name: Some(format!("shelf board {i}")),
            });
        }
        Scene { obstacles }
    }

    /// The free inside of every cell, bottom first.
    pub fn cells(&self) -> Vec<Cell> {
        let t = self.board_thickness / 2.0;
        (0..self.boards.max(2) - 1)
            .map(|i| Cell {
                lo: [
                    self.front_x,
                    self.center_y - self.width / 2.0 + 2.0 * self.pole_radius,
                    self.board_z(i) + t,
                ],
                hi: [
                    self.front_x + self.depth,
                    self.center_y + self.width / 2.0 - 2.0 * self.pole_radius,
                    self.board_z(i + 1) - t,
                ],
            })
            .collect()
    }
}

/// One planning problem: start configuration and a goal TCP position, with the IK witness that
/// proves the goal reachable by a collision-free configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShelfInstance {
    /// Index in its set (or the seed it was drawn with).
    pub id: u64,
    /// Start configuration.
    pub start: [f64; DOF],
    /// Goal TCP position.
    pub goal: [f64; 3],
    /// Which cell the goal is in (0 = bottom).
    pub cell: usize,
    /// A collision-free configuration whose TCP is within 1 cm of the goal.
    pub witness: [f64; DOF],
}

/// Margin kept between a sampled goal and the cell's walls, metres.
pub const GOAL_MARGIN: f64 = 0.08;

/// Finds a collision-free configuration reaching `goal` (within `tol`) by damped least squares
/// from the neutral configuration and from `tries` random seeds drawn from `rng`.
pub fn reachable(
    checker: &CollisionChecker,
    goal: DVec3,
    tol: f64,
    tries: usize,
    rng: &mut ChaCha8Rng,
) -> Option<[f64; DOF]> {
    let neutral = clamp_to_limits(&NEUTRAL);
    for t in 0..=tries {
        let seed: [f64; DOF] = if t == 0 {
            neutral
        } else {
            std::array::from_fn(|i| rng.random_range(Q_MIN[i]..Q_MAX[i]))
        };
        let (q, err) = ik_position(goal, &seed, 300);
        if err <= tol && checker.is_valid(&q) {
            return Some(q);
        }
    }
    None
}

/// Draws instance `id` of the shelf task: a goal uniform in the front half of a uniformly chosen
/// cell (kept `GOAL_MARGIN` from the walls), redrawn until [`reachable`] finds a witness.
pub fn instance(shelf: &ShelfConfig, checker: &CollisionChecker, id: u64) -> ShelfInstance {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5E1F_0000 ^ id);
    let cells = shelf.cells();
    loop {
        let cell = rng.random_range(0..cells.len());
        let c = cells[cell];
        let goal = [
            rng.random_range(c.lo[0] + GOAL_MARGIN * 0.5..c.lo[0] + shelf.depth / 2.0),
            rng.random_range(c.lo[1] + GOAL_MARGIN..c.hi[1] - GOAL_MARGIN),
            rng.random_range(c.lo[2] + GOAL_MARGIN..c.hi[2] - GOAL_MARGIN),
        ];
        if let Some(witness) = reachable(checker, DVec3::from_array(goal), 0.01, 8, &mut rng) {
            return ShelfInstance {
                id,
                start: clamp_to_limits(&NEUTRAL),
                goal,
                cell,
                witness,
            };
        }
    }
}

/// The fixed test set: instances 0..n of the default shelf (every experiment uses the first 100).
pub fn test_set(shelf: &ShelfConfig, n: u64) -> Vec<ShelfInstance> {
    let checker = CollisionChecker::new(&shelf.scene());
    (0..n).map(|id| instance(shelf, &checker, id)).collect()
}
