//! The hand-made heuristic for ePA*SE (in the style of SMPL's BFS heuristic): a breadth-first
//! (Dijkstra, 26-connected) distance from the goal over a voxel grid of the free workspace,
//! looked up at the TCP, falling back to the straight-line TCP distance where the grid has no
//! answer (outside the grid, or in a voxel cut off from the goal).

use super::scene::{Prepared, Scene};
use glam::DVec3;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Distances (metres) from every free voxel to the goal.
#[derive(Clone, Debug)]
pub struct VoxelHeuristic {
    lo: DVec3,
    cell: f64,
    dims: [usize; 3],
    dist: Vec<f32>,
    goal: DVec3,
}

#[derive(PartialEq)]
struct Item(f32, usize);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0)
    }
}

impl VoxelHeuristic {
    /// Builds the grid over the box `[lo, hi]` with voxels of `cell` metres; a voxel is occupied
    /// when its centre is closer than `inflation` to an obstacle (so corridors narrower than
    /// the hand are closed).
    pub fn new(
        scene: &Scene,
        goal: DVec3,
        lo: DVec3,
        hi: DVec3,
        cell: f64,
        inflation: f64,
    ) -> Self {
        let dims = [0, 1, 2].map(|i| (((hi[i] - lo[i]) / cell).ceil() as usize).max(1));
        let n = dims[0] * dims[1] * dims[2];
        let prepared: Vec<Prepared> = scene.obstacles.iter().map(Prepared::new).collect();
        let center = |i: usize, j: usize, k: usize| {
            lo + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * cell
        };
        let idx = |i: usize, j: usize, k: usize| (i * dims[1] + j) * dims[2] + k;
        let mut free = vec![true; n];
        for i in 0..dims[0] {
            for j in 0..dims[1] {
                for k in 0..dims[2] {
                    let c = center(i, j, k);
                    free[idx(i, j, k)] = prepared.iter().all(|o| o.signed_distance(c) >= inflation);
                }
            }
        }
        let mut dist = vec![f32::INFINITY; n];
        let mut heap = BinaryHeap::new();
        let g = ((goal - lo) / cell).floor();
        let inside = |v: DVec3| (0..3).all(|a| v[a] >= 0.0 && (v[a] as usize) < dims[a]);
        if inside(g) {
            // Seed the goal voxel and its neighbours (the goal itself may sit near a board).
            let (gi, gj, gk) = (g.x as i64, g.y as i64, g.z as i64);
            for di in -1..=1 {
                for dj in -1..=1 {
                    for dk in -1..=1 {
                        let (a, b, c) = (gi + di, gj + dj, gk + dk);
                        if a < 0
                            || b < 0
                            || c < 0
                            || a as usize >= dims[0]
                            || b as usize >= dims[1]
                            || c as usize >= dims[2]
                        {
                            continue;
                        }
                        let id = idx(a as usize, b as usize, c as usize);
                        if free[id] || (di, dj, dk) == (0, 0, 0) {
                            let d =
                                (center(a as usize, b as usize, c as usize) - goal).length() as f32;
                            if d < dist[id] {
                                dist[id] = d;
                                heap.push(Item(d, id));
                            }
                        }
                    }
                }
            }
        }
        let steps: Vec<(i64, i64, i64, f32)> = (-1..=1)
            .flat_map(|a| (-1..=1).flat_map(move |b| (-1..=1).map(move |c| (a, b, c))))
            .filter(|&(a, b, c)| (a, b, c) != (0, 0, 0))
            .map(|(a, b, c)| {
                (
                    a,
                    b,
                    c,
                    (cell * (((a * a + b * b + c * c) as f64).sqrt())) as f32,
                )
            })
            .collect();
        while let Some(Item(d, id)) = heap.pop() {
            if d > dist[id] {
                continue;
            }
            let (i, rest) = (id / (dims[1] * dims[2]), id % (dims[1] * dims[2]));
            let (j, k) = (rest / dims[2], rest % dims[2]);
            for &(a, b, c, w) in &steps {
                let (x, y, z) = (i as i64 + a, j as i64 + b, k as i64 + c);
                if x < 0
                    || y < 0
                    || z < 0
                    || x as usize >= dims[0]
                    || y as usize >= dims[1]
                    || z as usize >= dims[2]
                {
                    continue;
                }
                let nid = idx(x as usize, y as usize, z as usize);
                if !free[nid] {
                    continue;
                }
                let nd = d + w;
                if nd < dist[nid] {
                    dist[nid] = nd;
                    heap.push(Item(nd, nid));
                }
            }
        }
        VoxelHeuristic {
            lo,
            cell,
            dims,
            dist,
            goal,
        }
    }

    /// Distance (metres) from point `p` to the goal through free voxels; the straight-line
    /// distance where the grid has no finite answer. Never below the straight line.
    pub fn distance(&self, p: DVec3) -> f64 {
        let straight = (p - self.goal).length();
        let v = ((p - self.lo) / self.cell).floor();
        if (0..3).any(|a| v[a] < 0.0 || v[a] as usize >= self.dims[a]) {
            return straight;
        }
        let id = (v.x as usize * self.dims[1] + v.y as usize) * self.dims[2] + v.z as usize;
        let d = self.dist[id] as f64;
        if d.is_finite() {
            d.max(straight)
        } else {
            straight
        }
    }

    /// A point to head for from `p`: `steps` voxels down the distance field's steepest descent
    /// (the goal itself once it is that close, or where the grid has no answer).
    pub fn descent_target(&self, p: DVec3, steps: usize) -> DVec3 {
        let v = ((p - self.lo) / self.cell).floor();
        if (0..3).any(|a| v[a] < 0.0 || v[a] as usize >= self.dims[a]) {
            return self.goal;
        }
        let (mut i, mut j, mut k) = (v.x as i64, v.y as i64, v.z as i64);
        let at = |i: i64, j: i64, k: i64| -> f32 {
            if i < 0
                || j < 0
                || k < 0
                || i as usize >= self.dims[0]
                || j as usize >= self.dims[1]
                || k as usize >= self.dims[2]
            {
                return f32::INFINITY;
            }
            self.dist[(i as usize * self.dims[1] + j as usize) * self.dims[2] + k as usize]
        };
        if !at(i, j, k).is_finite() {
            return self.goal;
        }
        for _ in 0..steps {
            let mut best = (at(i, j, k), i, j, k);
            for a in -1..=1 {
                for b in -1..=1 {
                    for c in -1..=1 {
                        let d = at(i + a, j + b, k + c);
                        if d < best.0 {
                            best = (d, i + a, j + b, k + c);
                        }
                    }
                }
            }
            if (best.1, best.2, best.3) == (i, j, k) {
                break;
            }
            (i, j, k) = (best.1, best.2, best.3);
        }
        let target =
            self.lo + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * self.cell;
        if (target - self.goal).length() <= 1.5 * self.cell
            || (p - self.goal).length() <= (target - p).length()
        {
            self.goal
        } else {
            target
        }
    }

    /// Fraction of voxels that reach the goal (for reports).
    pub fn reachable_fraction(&self) -> f64 {
        self.dist.iter().filter(|d| d.is_finite()).count() as f64 / self.dist.len() as f64
    }
}
