//! The toy domain's hand-made proposer (no network) and its critics: the straight-line
//! distance and a distance field through the free space.

use super::ToyDomain;
use crate::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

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
