//! A Panda-Shelf problem as a request names it ([`PandaProblem`]): a shelf instance, optionally
//! among other obstacles and towards another goal; and the test set built once
//! ([`TestSet`]).

use super::collision::CollisionChecker;
use super::kinematics::DOF;
use super::kinematics::{clamp_to_limits, NEUTRAL};
use super::proposer::PandaHandProposer;
use super::scene::Scene;
use super::shelf::{self, ShelfConfig};
use super::PandaDomain;
use crate::domain::spec::{HandCritic, ProblemSpec, SpecError, StateError};
use crate::domain::{DomainError, DomainKind};
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// Panda-Shelf test-set size (instances `0..TEST_INSTANCES`).
pub const TEST_INSTANCES: u64 = 100;

/// A Panda-Shelf problem (JSON: the fields beside `"domain": "panda-shelf"` of a request).
/// The start is the neutral configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PandaProblem {
    /// Shelf instance (any index; `0..100` is the test set; default 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<u64>,
    /// Plan among these obstacles instead of the shelf.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<Scene>,
    /// The goal TCP position (metres, base frame) instead of the instance's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal: Option<[f64; 3]>,
    /// The critic of the hand-made proposer (default: the distance field).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hand_critic: Option<HandCritic>,
}

impl PandaProblem {
    /// Shelf instance `id`.
    pub fn test(id: u64) -> PandaProblem {
        PandaProblem {
            instance: Some(id),
            ..PandaProblem::default()
        }
    }

    /// The test-set index this spec names, when it is one of the test set unchanged (no scene,
    /// no goal of its own): the planner builds those once ([`TestSet`]).
    pub fn test_index(&self) -> Option<u64> {
        let id = self.instance.unwrap_or(0);
        (self.scene.is_none() && self.goal.is_none() && id < TEST_INSTANCES).then_some(id)
    }
}

/// A Panda-Shelf problem: shelf instance `id` (any index; `0..100` is the test set), optionally
/// among the obstacles of `scene` instead of the shelf and towards `goal` instead of the
/// instance's goal. The start is the neutral configuration.
pub fn problem(
    id: u64,
    scene: Option<Scene>,
    goal: Option<[f64; 3]>,
) -> Result<PandaDomain, DomainError> {
    let shelf_cfg = ShelfConfig::default();
    let goal = match goal {
        Some(g) => g,
        None => shelf::instance(&shelf_cfg, &CollisionChecker::new(&shelf_cfg.scene()), id).goal,
    };
    let scene = scene.unwrap_or_else(|| shelf_cfg.scene());
    PandaDomain::new(scene, clamp_to_limits(&NEUTRAL), goal, Default::default())
}

impl ProblemSpec for PandaProblem {
    const KIND: DomainKind = DomainKind::PandaShelf;
    const FIELDS: &'static [&'static str] = &["instance", "scene", "goal", "hand_critic"];
    const DEFAULT_W: f64 = crate::policy::weights::MODEL_W;
    type Domain = PandaDomain;
    type Hand = PandaHandProposer;

    fn build(&self) -> Result<PandaDomain, SpecError> {
        Ok(problem(
            self.instance.unwrap_or(0),
            self.scene.clone(),
            self.goal,
        )?)
    }

    fn hand_proposer(&self, domain: &PandaDomain) -> PandaHandProposer {
        match self.hand_critic.unwrap_or(HandCritic::Field) {
            HandCritic::Euclidean => PandaHandProposer::new(domain.config().clone()),
            HandCritic::Field => PandaHandProposer::for_domain(domain),
        }
    }

    fn parse_state(values: &[f64]) -> Result<[f64; DOF], StateError> {
        <[f64; DOF]>::try_from(values).map_err(|_| StateError::WrongLength {
            domain: Self::KIND,
            expected: DOF,
            got: values.len(),
        })
    }
}

/// The Panda-Shelf test set, each instance built on first use (each takes a reachability
/// search and a voxel heuristic, about 30 ms) and kept.
pub struct TestSet {
    cells: Vec<OnceLock<PandaDomain>>,
}

impl Default for TestSet {
    fn default() -> Self {
        TestSet {
            cells: (0..TEST_INSTANCES).map(|_| OnceLock::new()).collect(),
        }
    }
}

impl TestSet {
    /// Test instance `id`, built now if it was not; `None` beyond the test set
    /// (`id >= TEST_INSTANCES`).
    pub fn get(&self, id: u64) -> Option<&PandaDomain> {
        let cell = self.cells.get(usize::try_from(id).ok()?)?;
        Some(cell.get_or_init(|| build_test(id)))
    }

    /// Builds every instance not built yet, on every core; returns how many this call built.
    pub fn build_all(&self) -> usize {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
        let next = AtomicUsize::new(0);
        let built = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..workers.min(self.cells.len()) {
                s.spawn(|| loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(cell) = self.cells.get(i) else {
                        break;
                    };
                    cell.get_or_init(|| {
                        built.fetch_add(1, Ordering::Relaxed);
                        build_test(i as u64)
                    });
                });
            }
        });
        built.into_inner()
    }
}

fn build_test(id: u64) -> PandaDomain {
    problem(id, None, None).expect("shelf instances are valid")
}
