//! Demonstrations from search: PACHS on training instances (from their starts, or from states
//! of the proposer's own failed rollouts), every solved plan replayed into a [`Demos`] file.
//! `pachs demos` and the trainer's search distillation both collect with [`collect_demos`].

use super::demos::Demos;
use super::error::TrainError;
use super::tasks::Task;
use crate::domain::Domain;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Makes the proposer of one instance (e.g. a hand-made proposer with the instance's field).
pub type ProposerFactory<D> = dyn Fn(&D) -> Result<Box<dyn crate::policy::ProposerHandle>, String>;

/// Where a demonstration search gets its actions.
pub enum DemoProposer<'a, D> {
    /// One proposer for every instance (a network).
    Shared(&'a dyn crate::policy::ProposerHandle),
    /// A proposer made for each instance.
    PerInstance(&'a ProposerFactory<D>),
}

/// Where the searches of [`collect_demos`] start on each training instance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DemoStarts {
    /// One search from the instance's own start.
    #[default]
    Start,
    /// DAgger-style relabelling of the deployed policy's own states (Ross et al., 2011): the
    /// proposer's mean-action rollout (at most `horizon` steps) runs from the instance's start
    /// first. When it reaches the goal, nothing is searched (the policy needs no correction
    /// there). When it fails, `per_instance` searches start from states spaced evenly along its
    /// prefix that ends closest to the goal, the last one at that closest state (where the
    /// policy went wrong), so the solutions teach the actions from the states the policy
    /// actually reaches rather than only from the search's own.
    Rollout {
        /// Searches per failed rollout (at least 1).
        per_instance: usize,
        /// Most rollout steps (at least 1).
        horizon: usize,
    },
}

impl DemoStarts {
    /// Refuses a zero count or horizon.
    pub fn check(&self) -> Result<(), TrainError> {
        match *self {
            DemoStarts::Rollout {
                per_instance,
                horizon,
            } if per_instance == 0 || horizon == 0 => Err(TrainError::Config(
                "demonstration starts from rollouts need per_instance and horizon >= 1".into(),
            )),
            _ => Ok(()),
        }
    }

    /// The indices into a rollout prefix of `len` states (`len >= 1`) that searches start
    /// from: `per_instance` evenly spaced, the last at `len - 1`, increasing, no repeats (fewer
    /// when the prefix is short; `[0]` for a prefix of the start alone).
    pub fn indices(per_instance: usize, len: usize) -> Vec<usize> {
        let (n, m) = (per_instance.max(1), len.saturating_sub(1));
        let mut idx: Vec<usize> = (1..=n).map(|j| (m * j + n / 2) / n).collect();
        idx.dedup();
        idx
    }
}

/// What [`collect_demos`] runs.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectConfig {
    /// The PACHS settings of every search.
    pub pachs: crate::search::pachs::PachsConfig,
    /// Edge budget of each search.
    pub budget_edges: u64,
    /// Training instances drawn.
    pub instances: usize,
    /// Seed of the instance draw.
    pub seed: u64,
    /// Where the searches start.
    pub starts: DemoStarts,
}

impl Default for CollectConfig {
    fn default() -> Self {
        CollectConfig {
            pachs: crate::search::pachs::PachsConfig::default(),
            budget_edges: 100_000,
            instances: 200,
            seed: 0,
            starts: DemoStarts::Start,
        }
    }
}

/// What [`collect_demos`] did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CollectReport {
    /// Training instances drawn.
    pub instances: usize,
    /// Searches run (one per instance from the start; per failed rollout with
    /// [`DemoStarts::Rollout`]).
    pub searches: usize,
    /// Searches solved (their plans were added).
    pub solved: usize,
    /// With [`DemoStarts::Rollout`]: rollouts that reached the goal themselves (nothing searched).
    pub rollouts_solved: usize,
    /// With [`DemoStarts::Rollout`]: states of failed rollouts the domain refused as a start
    /// (not searched).
    pub starts_refused: usize,
    /// Transitions added.
    pub transitions: usize,
    /// Edges evaluated by the searches.
    pub edges_evaluated: u64,
    /// Edges evaluated by the rollouts ([`DemoStarts::Rollout`]).
    pub rollout_edges_evaluated: u64,
    /// Wall seconds.
    pub wall_s: f64,
}

/// Runs PACHS on `cfg.instances` training instances of `task` (drawn from `cfg.seed`; never
/// test ids), from where `cfg.starts` says, and appends every solved plan, replayed through its
/// domain, to `out`.
pub fn collect_demos<T: Task>(
    task: &T,
    proposer: DemoProposer<'_, T::D>,
    cfg: &CollectConfig,
    out: &mut Demos,
    on_instance: Option<&dyn Fn()>,
) -> Result<CollectReport, TrainError> {
    use crate::domain::execution::Rooted;
    cfg.starts.check()?;
    if cfg.budget_edges == 0 {
        return Err(TrainError::Config(
            "demonstration searches need an edge budget >= 1".into(),
        ));
    }
    let planner = crate::search::pachs::Pachs::new(cfg.pachs.clone())
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let search_err = |e: crate::search::SearchError| TrainError::Search(e.to_string());
    let t0 = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut r = CollectReport {
        instances: cfg.instances,
        ..CollectReport::default()
    };
    let budget = crate::search::Budget::edges(cfg.budget_edges);
    for _ in 0..cfg.instances {
        let domain = task.sample(&mut rng);
        let made;
        let p: &dyn crate::policy::ProposerHandle = match &proposer {
            DemoProposer::Shared(p) => *p,
            DemoProposer::PerInstance(make) => {
                made = make(&domain).map_err(TrainError::Search)?;
                made.as_ref()
            }
        };
        match cfg.starts {
            DemoStarts::Start => search_into(&planner, &domain, p, &budget, &mut r, out)?,
            DemoStarts::Rollout {
                per_instance,
                horizon,
            } => {
                let ro = crate::search::rollout::SingleRollout::new(
                    crate::search::rollout::SingleRolloutConfig { horizon },
                )
                .map_err(search_err)?
                .plan(&domain, p, &crate::search::Budget::edges(horizon as u64))
                .map_err(search_err)?;
                r.rollout_edges_evaluated += ro.stats.edges_evaluated;
                if ro.outcome.is_solved() {
                    r.rollouts_solved += 1;
                } else {
                    let states = &ro.outcome.plan().states;
                    for i in DemoStarts::indices(per_instance, states.len()) {
                        // States of a rollout passed its edges' checks; one the domain still
                        // refuses as a start (e.g. on the goal) is skipped.
                        let Ok(rooted) = Rooted::new(&domain, states[i].clone()) else {
                            r.starts_refused += 1;
                            continue;
                        };
                        search_into(&planner, &rooted, p, &budget, &mut r, out)?;
                    }
                }
            }
        }
        if let Some(f) = on_instance {
            f();
        }
    }
    r.wall_s = t0.elapsed().as_secs_f64();
    Ok(r)
}

/// One demonstration search in `domain`; a solved plan goes, replayed, into `out`.
fn search_into<D: Domain>(
    planner: &crate::search::pachs::Pachs,
    domain: &D,
    proposer: &dyn crate::policy::ProposerHandle,
    budget: &crate::search::Budget,
    r: &mut CollectReport,
    out: &mut Demos,
) -> Result<(), TrainError> {
    let report = planner
        .plan(domain, proposer, budget)
        .map_err(|e| TrainError::Search(e.to_string()))?;
    r.searches += 1;
    r.edges_evaluated += report.stats.edges_evaluated;
    if report.outcome.is_solved() {
        r.solved += 1;
        r.transitions += out.push_plan(domain, report.outcome.plan())?;
    }
    Ok(())
}
