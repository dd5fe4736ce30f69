//! One run of a suite: its model (loaded once per domain), its test instance (built once per
//! variant), and the open-loop search or closed-loop episode that gives its [`RunResult`].

use super::spec::{Mode, RunSpec};
use super::{RunResult, SuiteError};
use crate::experiments::closed_loop::{self, WorldChoice, WorldError};
use pachs::domain::panda::PandaDomain;
use pachs::domain::pusht::{PushTDomain, Variant};
use pachs::domain::{Domain, DomainKind};
use pachs::models;
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::ProposerHandle;
use pachs::replan::{ReplanConfig, ReplanError};
use pachs::search::{run_algorithm, AlgoParams};
use pachs::search::{Budget, SearchError};
use pachs::train::tasks::{PandaShelfTask, PushTTask, Task};
use pachs::util::UnknownName;
use std::collections::HashMap;
use std::path::PathBuf;

/// Where the models come from and how they run.
#[derive(Clone, Debug)]
pub struct RunContext {
    /// Weights per domain (default: the shipped ones).
    pub weights: HashMap<String, PathBuf>,
    /// The network backend.
    pub backend: BackendChoice,
}

impl Default for RunContext {
    fn default() -> Self {
        RunContext {
            weights: HashMap::new(),
            backend: BackendChoice::Cpu,
        }
    }
}

/// The proposers of a run: one dispatcher per domain, loaded on first use.
pub(super) struct Models {
    pub(super) ctx: RunContext,
    pub(super) loaded: HashMap<String, Dispatcher>,
}

impl Models {
    /// The dispatcher of `domain`, loaded (and checked against the domain) on first use.
    fn get(&mut self, domain: &str) -> Result<&Dispatcher, SuiteError> {
        if !self.loaded.contains_key(domain) {
            let path = match self.ctx.weights.get(domain) {
                Some(p) => p.clone(),
                None => models::shipped_for(domain)
                    .ok_or_else(|| SuiteError::Model(format!("no shipped weights for {domain}")))?,
            };
            models::check_model_for(&path, domain).map_err(|e| SuiteError::Model(e.to_string()))?;
            let card = models::card_search(Some(&path));
            let d = models::network_dispatcher(
                &path,
                card.std_scale,
                self.ctx.backend,
                DispatcherConfig::default(),
            )
            .map_err(|e| SuiteError::Model(e.to_string()))?;
            self.loaded.insert(domain.to_string(), d);
        }
        Ok(&self.loaded[domain])
    }

    /// The search settings of `spec`: its threads and seed, the model card's settings.
    fn params(&self, spec: &RunSpec) -> AlgoParams {
        let path = self
            .ctx
            .weights
            .get(&spec.domain)
            .cloned()
            .or_else(|| models::shipped_for(&spec.domain));
        let card = models::card_search(path.as_deref());
        AlgoParams {
            threads: spec.threads,
            w: pachs::policy::weights::MODEL_W,
            seed: spec.instance,
            horizon: pachs::domain::default_horizon(&spec.domain),
            ..AlgoParams::default()
        }
        .with_card(&card)
    }
}

/// Test sets, built once per (domain, variant).
#[derive(Default)]
pub(super) struct Instances {
    panda: Vec<PandaDomain>,
    pusht: HashMap<String, Vec<PushTDomain>>,
}

impl Instances {
    /// The first `n` Panda-Shelf test instances (built once).
    fn panda(&mut self, n: usize) -> &[PandaDomain] {
        if self.panda.len() < n {
            self.panda = PandaShelfTask::default().test_set(n);
        }
        &self.panda
    }
    /// The first `n` PushT test instances of `variant` (built once per variant).
    fn pusht(&mut self, variant: &str, n: usize) -> Result<&[PushTDomain], UnknownName> {
        let v: Variant = variant.parse()?;
        let e = self.pusht.entry(variant.to_string()).or_default();
        if e.len() < n {
            *e = PushTTask::new(v).test_set(n);
        }
        Ok(e)
    }
}

/// Runs one spec.
pub(super) fn execute(
    suite: &str,
    spec: &RunSpec,
    models: &mut Models,
    instances: &mut Instances,
    n: usize,
    machine: &str,
) -> Result<RunResult, SuiteError> {
    let params = models.params(spec);
    let err = |reason: String| SuiteError::Run {
        id: spec.id(),
        reason,
    };
    let proposer = models.get(&spec.domain)?;
    let before = proposer.stats();
    let kind: DomainKind = spec
        .domain
        .parse()
        .map_err(|e: UnknownName| err(e.to_string()))?;
    let mut res = match kind {
        DomainKind::Toy => {
            return Err(err(
                "the suite runs trained models: panda-shelf or pusht".into()
            ))
        }
        DomainKind::PandaShelf => {
            let set = instances.panda(n);
            let d = set
                .get(spec.instance as usize)
                .ok_or_else(|| err("no such instance".into()))?;
            one(spec, d, proposer, &params, closed_loop::panda_world)
        }
        DomainKind::Pusht => {
            let set = instances
                .pusht(&spec.variant, n)
                .map_err(|e| err(e.to_string()))?;
            let d = set
                .get(spec.instance as usize)
                .ok_or_else(|| err("no such instance".into()))?;
            one(spec, d, proposer, &params, closed_loop::pusht_world)
        }
    }
    .map_err(|e| err(e.to_string()))?;
    let used = proposer.stats().since(&before);
    res.mean_batch = (used.submissions > 0).then(|| used.mean_batch());
    res.suite = suite.into();
    res.machine = machine.into();
    Ok(res)
}

/// Why one run of a spec failed once its model and instance were there ([`one`]).
#[derive(Debug, thiserror::Error)]
enum RunError {
    /// The closed-loop world's name is unknown.
    #[error(transparent)]
    WorldName(#[from] UnknownName),
    /// The world could not be made.
    #[error(transparent)]
    World(#[from] WorldError),
    /// The open-loop search failed.
    #[error(transparent)]
    Search(#[from] SearchError),
    /// The closed-loop episode failed.
    #[error(transparent)]
    Episode(#[from] ReplanError),
}

/// Runs `spec` on one instance `domain`: one search (open loop) or one episode in `world`
/// (closed loop), as a result whose suite, machine and batch fields the caller fills.
fn one<D: Domain>(
    spec: &RunSpec,
    domain: &D,
    proposer: &dyn ProposerHandle,
    params: &AlgoParams,
    world: impl Fn(
        &WorldChoice,
        u64,
    ) -> Result<Box<dyn pachs::domain::execution::ExecutionWorld<D>>, WorldError>,
) -> Result<RunResult, RunError> {
    let base = RunResult {
        suite: String::new(),
        id: spec.id(),
        spec: spec.clone(),
        status: String::new(),
        success: false,
        cost: 0.0,
        steps: 0,
        planning_time_s: 0.0,
        plan_times_s: Vec::new(),
        plans: 1,
        repairs: 0,
        plan_decrease_per_action: None,
        expansions: 0,
        edges_evaluated: 0,
        mean_batch: None,
        final_distance: 0.0,
        seed: params.seed,
        settings: params.clone(),
        machine: String::new(),
    };
    match &spec.mode {
        Mode::Open { budget_edges } => {
            let r = run_algorithm(
                spec.algorithm,
                params,
                domain,
                proposer,
                &Budget::edges(*budget_edges),
            )?;
            let plan = r.outcome.plan();
            Ok(RunResult {
                status: r.outcome.status().as_str().into(),
                success: r.outcome.is_solved(),
                cost: plan.cost(),
                steps: plan.steps(),
                planning_time_s: r.stats.wall_time_s,
                expansions: r.stats.expansions,
                edges_evaluated: r.stats.edges_evaluated,
                final_distance: domain.distance_to_goal(plan.last()),
                ..base
            })
        }
        Mode::Closed {
            budget_s,
            plan_edges,
            horizon,
            max_actions,
            world: world_name,
        } => {
            let mut w = world(&world_name.parse::<WorldChoice>()?, params.seed)?;
            let cfg = ReplanConfig {
                plan_time_s: *budget_s,
                plan_edges: *plan_edges,
                horizon: *horizon,
                max_actions: *max_actions,
                max_wall_s: budget_s * (*max_actions as f64 / *horizon as f64 + 1.0) + 60.0,
                ..ReplanConfig::default()
            };
            let e =
                closed_loop::episode(domain, w.as_mut(), spec.algorithm, params, proposer, &cfg)?;
            let times = e.planning_times();
            Ok(RunResult {
                status: e.end.as_str().into(),
                success: e.success,
                cost: e.executed_cost,
                steps: e.steps_executed,
                planning_time_s: times.iter().sum(),
                plan_times_s: times,
                plans: e.plans,
                repairs: e.repairs,
                plan_decrease_per_action: e.plan_decrease_per_action(),
                expansions: e.plan_records.iter().map(|p| p.expansions).sum(),
                edges_evaluated: e.plan_records.iter().map(|p| p.edges_evaluated).sum(),
                final_distance: e.final_distance,
                ..base
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pachs::domain::execution::ModelWorld;
    use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
    use pachs::policy::Locked;
    use pachs::search::Algorithm;

    #[test]
    fn a_closed_loop_run_in_an_unknown_world_is_refused_by_name() {
        let domain = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
        let proposer = Locked::new(ToyProposer::for_domain(&domain));
        let spec = RunSpec {
            table: "closed".into(),
            domain: "toy".into(),
            variant: String::new(),
            instance: 0,
            algorithm: Algorithm::Pachs,
            mode: Mode::Closed {
                budget_s: 0.1,
                plan_edges: Some(100),
                horizon: 5,
                max_actions: 10,
                world: "viscous".into(),
            },
            threads: 1,
        };
        let world = |_: &WorldChoice, _: u64| {
            Ok(Box::new(ModelWorld::new())
                as Box<
                    dyn pachs::domain::execution::ExecutionWorld<ToyDomain>,
                >)
        };
        let e = one(&spec, &domain, &proposer, &AlgoParams::default(), world).unwrap_err();
        assert!(matches!(&e, RunError::WorldName(UnknownName { name, .. }) if name == "viscous"));
        assert_eq!(
            e.to_string(),
            "unknown world `viscous` (none, maniskill, harsh, perturbed)"
        );
    }
}
