//! What the trainer trains on: a distribution of domain instances per task, the fixed test set
//! the evaluation uses, and the task's shaping potential and observation normalisation.
//!
//! Training instances are drawn from id ranges disjoint from the test sets' (`TRAIN_ID_BASE`
//! and up), so the evaluation is on held-out instances of the same distribution.

use crate::domain::panda::{self, shelf, PandaDomain};
use crate::domain::pusht::{self, PushTDomain, Variant};
use crate::domain::toy::{ToyConfig, ToyDomain};
use crate::domain::{Domain, DomainKind};
use crate::policy::weights::{ObsNorm, Potential, PotentialTerm};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// First instance id used for training (test sets use ids `0..n`).
pub const TRAIN_ID_BASE: u64 = 1 << 40;

/// A task: how to draw training instances and the held-out test instances.
pub trait Task: Sync {
    /// The domain.
    type D: Domain;
    /// Name (the domain's).
    fn name(&self) -> &'static str;
    /// Observation layout name and version (copied into the model card).
    fn observation_layout(&self) -> (String, u32);
    /// A training instance.
    fn sample(&self, rng: &mut ChaCha8Rng) -> Self::D;
    /// The first `n` test instances.
    fn test_set(&self, n: usize) -> Vec<Self::D>;
    /// The shaping potential (computed from the raw observation).
    fn potential(&self) -> Option<Potential>;
    /// Fixed observation normalisation.
    fn obs_norm(&self) -> Option<ObsNorm>;
    /// For hindsight relabelling: the goal a raw observation achieves (`None`: the task has no
    /// relabelable goal).
    fn achieved_goal(&self, _raw_obs: &[f32]) -> Option<Vec<f32>> {
        None
    }
    /// The raw observation with its goal replaced by `goal`.
    fn with_goal(&self, raw_obs: &[f32], _goal: &[f32]) -> Vec<f32> {
        raw_obs.to_vec()
    }
    /// Whether `achieved` satisfies `goal`.
    fn goal_reached(&self, _achieved: &[f32], _goal: &[f32]) -> bool {
        false
    }
    /// The task whose instances search distillation plans on, when it differs from the training
    /// episodes' (`None`: the same; see [`super::DistillConfig::curriculum`] and `random_share`).
    fn distillation_task(&self, _cfg: &super::DistillConfig) -> Option<Self>
    where
        Self: Sized,
    {
        None
    }
}

/// Observation layouts `[.., position (at p), goal (at g), goal - position (at d), ..]`.
fn relabel_goal(raw: &[f32], goal: &[f32], p: usize, g: usize, d: usize) -> Vec<f32> {
    let mut o = raw.to_vec();
    for i in 0..goal.len() {
        o[g + i] = goal[i];
        o[d + i] = goal[i] - raw[p + i];
    }
    o
}

fn within(a: &[f32], b: &[f32], tol: f64) -> bool {
    a.iter()
        .zip(b)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
        <= tol
}

/// The toy domain without obstacles: random start in the left part, random goal in the right.
#[derive(Clone, Debug, Default)]
pub struct ToyTask;

impl ToyTask {
    fn instance(rng: &mut ChaCha8Rng) -> ToyDomain {
        let cfg = ToyConfig {
            start: [rng.random_range(0.5..4.0), rng.random_range(0.5..9.5)],
            goal: [rng.random_range(6.0..9.5), rng.random_range(0.5..9.5)],
            ..ToyConfig::default()
        };
        ToyDomain::new(cfg).expect("open-field toy instances are valid")
    }
}

impl Task for ToyTask {
    type D = ToyDomain;
    fn name(&self) -> &'static str {
        "toy"
    }
    fn observation_layout(&self) -> (String, u32) {
        let (name, version) = DomainKind::Toy.observation_layout();
        (name.into(), version)
    }
    fn sample(&self, rng: &mut ChaCha8Rng) -> ToyDomain {
        ToyTask::instance(rng)
    }
    fn test_set(&self, n: usize) -> Vec<ToyDomain> {
        use rand::SeedableRng;
        (0..n as u64)
            .map(|i| ToyTask::instance(&mut ChaCha8Rng::seed_from_u64(0x70E5 ^ i)))
            .collect()
    }
    fn potential(&self) -> Option<Potential> {
        // Straight-line distance to the goal (observation 4..6 is goal - position): the exact
        // cost-to-go in an empty box.
        Some(Potential {
            terms: vec![PotentialTerm::Norm {
                indices: vec![4, 5],
                weight: 1.0,
            }],
        })
    }
    fn obs_norm(&self) -> Option<ObsNorm> {
        Some(ObsNorm {
            mean: vec![5.0, 5.0, 5.0, 5.0, 0.0, 0.0],
            std: vec![3.0; 6],
        })
    }
    fn achieved_goal(&self, raw: &[f32]) -> Option<Vec<f32>> {
        Some(raw[0..2].to_vec())
    }
    fn with_goal(&self, raw: &[f32], goal: &[f32]) -> Vec<f32> {
        relabel_goal(raw, goal, 0, 2, 4)
    }
    fn goal_reached(&self, a: &[f32], g: &[f32]) -> bool {
        within(a, g, ToyConfig::default().goal_radius)
    }
}

/// The Panda shelf with random goals in the cells (the test set's distribution).
#[derive(Clone, Debug)]
pub struct PandaShelfTask {
    /// The shelf.
    pub shelf: shelf::ShelfConfig,
    checker: panda::collision::CollisionChecker,
}

impl Default for PandaShelfTask {
    fn default() -> Self {
        let shelf = shelf::ShelfConfig::default();
        let checker = panda::collision::CollisionChecker::new(&shelf.scene());
        PandaShelfTask { shelf, checker }
    }
}

impl Task for PandaShelfTask {
    type D = PandaDomain;
    fn name(&self) -> &'static str {
        "panda-shelf"
    }
    fn observation_layout(&self) -> (String, u32) {
        let (name, version) = DomainKind::PandaShelf.observation_layout();
        (name.into(), version)
    }
    fn sample(&self, rng: &mut ChaCha8Rng) -> PandaDomain {
        let id = TRAIN_ID_BASE + rng.random_range(0..1u64 << 32);
        let inst = shelf::instance(&self.shelf, &self.checker, id);
        PandaDomain::shelf(&self.shelf, &inst).expect("shelf instances are valid")
    }
    fn test_set(&self, n: usize) -> Vec<PandaDomain> {
        shelf::test_set(&self.shelf, n as u64)
            .iter()
            .map(|i| PandaDomain::shelf(&self.shelf, i).expect("shelf instances are valid"))
            .collect()
    }
    fn potential(&self) -> Option<Potential> {
        // TCP distance to the goal (observation 13..16 is goal - TCP) times the domain's
        // metre-to-radian factor (`PandaConfig::cost_per_metre`).
        Some(Potential {
            terms: vec![PotentialTerm::Norm {
                indices: vec![13, 14, 15],
                weight: panda::PandaConfig::default().cost_per_metre as f32,
            }],
        })
    }
    fn obs_norm(&self) -> Option<ObsNorm> {
        None
    }
    // Observation layout v1: joints 0..7, TCP 7..10, goal 10..13, goal - TCP 13..16.
    fn achieved_goal(&self, raw: &[f32]) -> Option<Vec<f32>> {
        Some(raw[7..10].to_vec())
    }
    fn with_goal(&self, raw: &[f32], goal: &[f32]) -> Vec<f32> {
        relabel_goal(raw, goal, 7, 10, 13)
    }
    fn goal_reached(&self, a: &[f32], g: &[f32]) -> bool {
        within(a, g, panda::PandaConfig::default().goal_tolerance)
    }
}

/// PushT with one variant's instance distribution (the shipped model: `Fixed`).
#[derive(Clone, Debug)]
pub struct PushTTask {
    /// The variant.
    pub variant: Variant,
    /// Fraction of training episodes whose block starts near the goal pose (a reverse
    /// curriculum: the last pushes are learnt first); the test set is never changed.
    pub near_goal: f64,
    /// Fraction of training instances drawn from the `random` variant instead (random goal
    /// poses; 0: only `variant`'s). One model then serves the fixed and the random goal.
    pub random_share: f64,
    /// The state-key lattice of every instance (position cell in metres, yaw cell in radians;
    /// `None`: the domain's, [`pusht::PushTConfig::key_resolution`] and `yaw_resolution`).
    /// Only searches read it (distillation rounds, demonstrations); the physics does not.
    pub lattice: Option<(f64, f64)>,
}

impl PushTTask {
    /// The variant's own distribution, no curriculum.
    pub fn new(variant: Variant) -> Self {
        PushTTask {
            variant,
            near_goal: 0.0,
            random_share: 0.0,
            lattice: None,
        }
    }

    /// `cfg` on this task's lattice (unchanged when the task keeps the domain's).
    fn on_lattice(&self, mut cfg: pusht::PushTConfig) -> pusht::PushTConfig {
        if let Some((key, yaw)) = self.lattice {
            cfg.key_resolution = key;
            cfg.yaw_resolution = yaw;
        }
        cfg
    }
}

impl Task for PushTTask {
    type D = PushTDomain;
    fn name(&self) -> &'static str {
        "pusht"
    }
    fn observation_layout(&self) -> (String, u32) {
        let (name, version) = DomainKind::Pusht.observation_layout();
        (name.into(), version)
    }
    fn distillation_task(&self, cfg: &super::DistillConfig) -> Option<Self> {
        (!cfg.curriculum || cfg.random_share.is_some()).then(|| PushTTask {
            variant: self.variant,
            near_goal: if cfg.curriculum { self.near_goal } else { 0.0 },
            random_share: cfg.random_share.unwrap_or(self.random_share),
            lattice: self.lattice,
        })
    }
    fn sample(&self, rng: &mut ChaCha8Rng) -> PushTDomain {
        let id = TRAIN_ID_BASE + rng.random_range(0..1u64 << 32);
        let variant = if self.random_share > 0.0 && rng.random_bool(self.random_share.min(1.0)) {
            Variant::Random
        } else {
            self.variant
        };
        let cfg = self.on_lattice(pusht::instance(variant, id));
        if self.near_goal > 0.0 && rng.random_bool(self.near_goal.min(1.0)) {
            // The goal pose moved by up to 8 cm and 0.8 rad (scaled by a uniform factor), the
            // pusher where the instance put it; redrawn until the start is valid and not solved.
            for _ in 0..100 {
                let f = rng.random_range(0.2..1.0);
                let g = cfg.goal;
                let mut c = cfg.clone();
                c.start.block = pusht::geometry::Pose2::new(
                    g.x + f * rng.random_range(-0.08..0.08),
                    g.y + f * rng.random_range(-0.08..0.08),
                    g.yaw + f * rng.random_range(-0.8..0.8),
                );
                if let Ok(d) = PushTDomain::new(c) {
                    if !d.is_goal(&d.start()) {
                        return d;
                    }
                }
            }
        }
        PushTDomain::new(cfg).expect("instances are valid")
    }
    fn test_set(&self, n: usize) -> Vec<PushTDomain> {
        pusht::test_set(self.variant, n as u64)
            .into_iter()
            .map(|c| PushTDomain::new(self.on_lattice(c)).expect("instances are valid"))
            .collect()
    }
    fn potential(&self) -> Option<Potential> {
        // In cost units (a full 2 cm push costs 2): the block's distance to the goal at 4 per
        // push-length, its yaw error at the T's size (0.1 m/rad), and the pusher's distance to the
        // block centre at 2 per push-length, so that moving the pusher towards the block or the
        // block towards the goal pays for the step's travel. (At half these weights, the first
        // shaped run learnt to stand still: approaching gained exactly what travelling cost.)
        let per_m = 1.0
            / PushTDomain::new(pusht::PushTConfig::default())
                .expect("default")
                .config()
                .max_displacement as f32;
        Some(Potential {
            terms: vec![
                PotentialTerm::Norm {
                    indices: vec![10, 11],
                    weight: 4.0 * per_m,
                },
                PotentialTerm::Angle {
                    cos: 12,
                    sin: 13,
                    weight: 4.0 * per_m * 0.1,
                },
                PotentialTerm::NormDiff {
                    a: vec![0, 1],
                    b: vec![2, 3],
                    weight: 2.0 * per_m,
                },
            ],
        })
    }
    fn obs_norm(&self) -> Option<ObsNorm> {
        // Positions (metres) around the workspace centre at 0.1 m; cos/sin as they are.
        let (cx, cy) = (-0.15f32, -0.05f32);
        Some(ObsNorm {
            mean: vec![
                cx, cy, cx, cy, 0.0, 0.0, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            ],
            std: vec![
                0.1, 0.1, 0.1, 0.1, 1.0, 1.0, 0.1, 0.1, 1.0, 1.0, 0.1, 0.1, 1.0, 1.0,
            ],
        })
    }
    // Observation layout v2: pusher 0..2, block x, y, cos, sin 2..6, goal x, y, cos, sin 6..10,
    // the block in the goal's frame (x, y, cos, sin) 10..14. The achieved goal is the block's
    // pose as the observation writes a goal; success is the domain's (overlap >= 0.9).
    fn achieved_goal(&self, raw: &[f32]) -> Option<Vec<f32>> {
        Some(raw[2..6].to_vec())
    }
    fn with_goal(&self, raw: &[f32], goal: &[f32]) -> Vec<f32> {
        let mut o = raw.to_vec();
        o[6..10].copy_from_slice(&goal[..4]);
        let (b, g) = (pose_of(&raw[2..6]), pose_of(goal));
        let rel = g.relative(&b);
        o[10] = rel.x as f32;
        o[11] = rel.y as f32;
        o[12] = rel.yaw.cos() as f32;
        o[13] = rel.yaw.sin() as f32;
        o
    }
    fn goal_reached(&self, a: &[f32], g: &[f32]) -> bool {
        let success = pusht::PushTConfig::default().success_overlap;
        pusht::geometry::overlap(&pose_of(a), &pose_of(g)) >= success
    }
}

/// A PushT pose from an observation's `[x, y, cos, sin]`.
fn pose_of(v: &[f32]) -> pusht::geometry::Pose2 {
    pusht::geometry::Pose2::new(v[0] as f64, v[1] as f64, (v[3] as f64).atan2(v[2] as f64))
}
