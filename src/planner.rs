//! A long-lived planner for robot controllers and services: the models are loaded once, each
//! behind **one** batching dispatcher that every request shares, so concurrent searches fill
//! each other's network batches; [`Planner::plan`] is callable from any number of threads.
//!
//! A request ([`PlanRequest`], serde) names the problem (domain, instance or configuration, an
//! optional start state), the algorithm and its settings, a budget and the proposer; the answer
//! is the JSON object `pachs plan --json` prints (a [`serde_json::Value`]), plus the proposer's
//! name and what the shared dispatcher did meanwhile.
//!
//! [`Planner::verify`] replays a reported plan (for a client that received one over the wire);
//! [`Planner::simulate`] replays actions from a state (a closed-loop client's check that the
//! rest of its plan still works from where the robot is).
//!
//! Anytime access: [`Planner::plan_with_progress`] hands the search a
//! [`crate::search::Progress`] slot, where PACHS and ePA*SE publish their best partial plan
//! while they run.

use crate::domain::execution::Rooted;
use crate::domain::spec::{ProblemSpec, SpecError};
use crate::domain::{Domain, DomainError, DomainKind};
use crate::models;
use crate::policy::backend::BackendChoice;
use crate::policy::dispatch::{Dispatcher, DispatcherConfig};
use crate::policy::weights::{Layout, SearchDefaults};
use crate::policy::{Locked, ProposerHandle};
use crate::problem::{Problem, ProblemCache, ProblemVisitor};
use crate::search::{report_json, report_summary, run_algorithm, AlgoParams, Algorithm};
use crate::search::{Budget, Cancel, Progress, SearchError};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

pub use crate::domain::panda::problem::problem as panda_problem;
pub use crate::domain::pusht::problem::FRESH_PUSHT;
pub use crate::domain::spec::{FieldError, HandCritic};

/// How a [`Planner`] is built.
#[derive(Clone, Debug)]
pub struct PlannerConfig {
    /// Weights per domain (`panda-shelf`, `pusht`, `toy`); default: the shipped ones found.
    pub weights: BTreeMap<String, PathBuf>,
    /// How a domain's weights are read (key layout, proposal spread); a domain without an
    /// entry: [`ModelOptions::default`].
    pub model_options: BTreeMap<String, ModelOptions>,
    /// The networks' backend.
    pub backend: BackendChoice,
    /// The shared dispatchers' batching.
    pub dispatcher: DispatcherConfig,
    /// Most requests planning at once; more are refused with [`PlannerError::Busy`].
    pub max_concurrent: usize,
    /// Longest wall-clock limit a request may ask for (and the limit of one that names none).
    pub max_time_limit: Duration,
    /// Refuse settings a service must bound (`threads` <= 256, `k` and `beam_width` <= 1024,
    /// `horizon` <= 10,000, `widen` <= 64: a huge K or beam allocates inside one proposer call,
    /// which no time limit interrupts). `false` for a trusted caller such as the command line.
    pub cap_params: bool,
    /// Batch-invariant network answers: a request's answer then does not depend on the other
    /// requests that shared its batches, so a one-thread seeded request plans exactly as it
    /// does alone, under any load ([`crate::policy::network::NetworkProposer::with_batch_invariant`]; costs part of the
    /// batching gain on the CPU backends).
    pub batch_invariant: bool,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        let weights = DomainKind::ALL
            .into_iter()
            .filter_map(|d| models::shipped_for(d.name()).map(|p| (d.name().to_string(), p)))
            .collect();
        PlannerConfig {
            weights,
            model_options: BTreeMap::new(),
            backend: BackendChoice::Cpu,
            dispatcher: DispatcherConfig::default(),
            max_concurrent: 64,
            max_time_limit: Duration::from_secs(60),
            cap_params: true,
            batch_invariant: false,
        }
    }
}

/// How one model is loaded.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelOptions {
    /// Key layout of the weights file (ours, CleanRL's or ManiSkill's).
    pub layout: Layout,
    /// Multiplier of the actor's sampling standard deviation (`None`: the model card's
    /// `search.std_scale`, else 1).
    pub std_scale: Option<f32>,
}

/// Which proposer a request uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProposerChoice {
    /// The domain's loaded model when there is one, else the hand-made proposer.
    #[default]
    Auto,
    /// The loaded model (an error when the planner has none for the domain).
    Model,
    /// The domain's hand-made proposer.
    Hand,
}

/// A request's budget. At least the wall-clock limit applies: a request without one gets the
/// planner's `max_time_limit`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BudgetSpec {
    /// Most edges evaluated.
    pub max_edges: Option<u64>,
    /// Most expansions.
    pub max_expansions: Option<u64>,
    /// Wall-clock limit, seconds.
    pub time_limit_s: Option<f64>,
}

/// One planning request: the problem ([`Problem`], typed by domain) and how to plan it. JSON:
/// one flat object, the problem's `"domain"` tag and its spec's fields beside the algorithm,
/// settings, budget and proposer (`{"domain": "pusht", "instance": 3, "algorithm": "pachs"}`);
/// a field of another domain's spec is refused by name. In Rust: [`PlanRequest::new`] and its
/// fields (the type is `non_exhaustive`, so fields added later do not break a caller).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[non_exhaustive]
pub struct PlanRequest {
    /// The problem.
    #[serde(flatten)]
    pub problem: Problem,
    /// Plan from this state instead of the problem's start ([`crate::domain::Domain::state_to_vec`]
    /// layout: toy x, y; Panda 7 joints; PushT pusher x, y, block x, y, yaw).
    pub start: Option<Vec<f64>>,
    /// The algorithm.
    pub algorithm: Algorithm,
    /// Algorithm settings (fields not given: the model card's search settings, else defaults).
    pub params: Option<serde_json::Value>,
    /// The budget.
    pub budget: BudgetSpec,
    /// The proposer.
    pub proposer: ProposerChoice,
}

/// The JSON form of a [`PlanRequest`]: the fields of every request, the problem's left as an
/// object for [`Problem::from_json`] (which names a field of another domain).
#[derive(Deserialize)]
struct WireRequest {
    #[serde(default)]
    start: Option<Vec<f64>>,
    #[serde(default = "default_algorithm")]
    algorithm: Algorithm,
    #[serde(default)]
    params: Option<serde_json::Value>,
    #[serde(default)]
    budget: BudgetSpec,
    #[serde(default)]
    proposer: ProposerChoice,
    #[serde(flatten)]
    problem: serde_json::Map<String, serde_json::Value>,
}

impl<'de> Deserialize<'de> for PlanRequest {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let w = WireRequest::deserialize(d)?;
        Ok(PlanRequest {
            problem: Problem::from_json(w.problem).map_err(serde::de::Error::custom)?,
            start: w.start,
            algorithm: w.algorithm,
            params: w.params,
            budget: w.budget,
            proposer: w.proposer,
        })
    }
}

impl PlanRequest {
    /// The fields of the problem that do not go together, found without a model or a domain (a
    /// front end runs this before it loads a model; every plan, simulate and verify runs it
    /// too): a PushT config beside `instance`, `instance_seed` or `variant`, and `instance`
    /// beside `instance_seed` ([`ProblemSpec::check`]). A field of another domain cannot be
    /// held by the typed problem: JSON with one is refused when it is read.
    pub fn check_fields(&self) -> Result<(), FieldError> {
        self.problem.check()
    }

    /// A request for `problem` with every other field at its default (PACHS, the planner's
    /// time limit, the automatic proposer): `PlanRequest::new(PushTProblem::test(Variant::Random, 3))`.
    pub fn new(problem: impl Into<Problem>) -> PlanRequest {
        PlanRequest {
            problem: problem.into(),
            start: None,
            algorithm: default_algorithm(),
            params: None,
            budget: BudgetSpec::default(),
            proposer: ProposerChoice::Auto,
        }
    }

    /// A request for `kind`'s default problem (the toy's wall, test instance 0 of the others).
    pub fn for_domain(kind: DomainKind) -> PlanRequest {
        PlanRequest::new(Problem::default_for(kind))
    }
}

/// What [`Planner::plan_answer`] returns: the JSON report and its one-line summary.
#[derive(Clone, Debug)]
pub struct PlanAnswer {
    /// The JSON object `pachs plan --json` prints (with the proposer's name).
    pub report: serde_json::Value,
    /// The human-readable summary `pachs plan` prints.
    pub summary: String,
}

fn default_algorithm() -> Algorithm {
    Algorithm::Pachs
}

/// Why a request was not planned (`non_exhaustive`: a match needs a catch-all arm).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlannerError {
    /// The request is malformed or out of range (a client error).
    #[error("bad request: {0}")]
    BadRequest(String),
    /// Fields of the request do not go together (a client error, like
    /// [`PlannerError::BadRequest`], with the fields named).
    #[error("bad request: {0}")]
    Field(#[from] FieldError),
    /// The problem is invalid (a start in collision, a goal outside the limits).
    #[error(transparent)]
    Domain(#[from] DomainError),
    /// Too many requests are planning.
    #[error("busy: {0} requests are planning (the limit)")]
    Busy(usize),
    /// The search failed (proposer error, a worker panic). An out-of-range algorithm
    /// parameter is a [`PlannerError::BadRequest`] instead.
    #[error(transparent)]
    Search(SearchError),
    /// A model could not be loaded.
    #[error("model: {0}")]
    Model(String),
}

struct Model {
    dispatcher: Dispatcher,
    card: SearchDefaults,
}

/// The long-lived planner (see the module docs).
pub struct Planner {
    cfg: PlannerConfig,
    models: BTreeMap<String, Model>,
    in_flight: AtomicUsize,
    /// The problems built once and kept (the Panda-Shelf test set, each instance on first
    /// use: a reachability search and a voxel heuristic).
    problems: ProblemCache,
}

/// Decrements the in-flight count when a request ends (also on a panic).
struct InFlight<'a>(&'a AtomicUsize);

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Planner {
    /// Loads every model of `cfg` (each checked against its domain) and starts its dispatcher.
    pub fn new(cfg: PlannerConfig) -> Result<Planner, PlannerError> {
        if cfg.max_concurrent == 0 {
            return Err(PlannerError::BadRequest(
                "max_concurrent must be positive".into(),
            ));
        }
        let mut m = BTreeMap::new();
        for (domain, path) in &cfg.weights {
            if models::domain_layout(domain).is_none() {
                return Err(PlannerError::Model(format!("unknown domain `{domain}`")));
            }
            models::check_model_for(path, domain)
                .map_err(|e| PlannerError::Model(e.to_string()))?;
            let mut card = models::card_search(Some(path));
            let opts = cfg.model_options.get(domain).cloned().unwrap_or_default();
            if let Some(s) = opts.std_scale {
                card.std_scale = s;
            }
            let dispatcher = models::network_dispatcher_layout(
                path,
                opts.layout,
                card.std_scale,
                cfg.backend,
                cfg.dispatcher.clone(),
                cfg.batch_invariant,
            )
            .map_err(|e| PlannerError::Model(e.to_string()))?;
            m.insert(domain.clone(), Model { dispatcher, card });
        }
        Ok(Planner {
            cfg,
            models: m,
            in_flight: AtomicUsize::new(0),
            problems: ProblemCache::default(),
        })
    }

    /// How this planner was built.
    pub fn config(&self) -> &PlannerConfig {
        &self.cfg
    }

    /// The domains with a loaded model.
    pub fn model_domains(&self) -> Vec<String> {
        self.models.keys().cloned().collect()
    }

    /// The domains whose model's dispatcher is broken (its proposer panicked): their requests
    /// fail until the planner is rebuilt.
    pub fn broken_models(&self) -> Vec<String> {
        self.models
            .iter()
            .filter(|(_, m)| m.dispatcher.is_broken())
            .map(|(d, _)| d.clone())
            .collect()
    }

    /// Requests planning now.
    pub fn in_flight(&self) -> usize {
        self.in_flight.load(Ordering::SeqCst)
    }

    /// The shared dispatcher of `domain`'s model (its statistics cover every request).
    pub fn dispatcher(&self, domain: &str) -> Option<&Dispatcher> {
        self.models.get(domain).map(|m| &m.dispatcher)
    }

    /// Plans one request (any thread; `cancel` stops it early).
    pub fn plan(
        &self,
        req: &PlanRequest,
        cancel: Option<Cancel>,
    ) -> Result<serde_json::Value, PlannerError> {
        self.plan_with_progress(req, cancel, None)
    }

    /// [`Planner::plan`], publishing the search's best partial plan into `progress` while it
    /// runs (anytime access from another thread: [`Progress::latest`]; PACHS and ePA*SE).
    pub fn plan_with_progress(
        &self,
        req: &PlanRequest,
        cancel: Option<Cancel>,
        progress: Option<Progress>,
    ) -> Result<serde_json::Value, PlannerError> {
        self.plan_answer(req, cancel, progress).map(|a| a.report)
    }

    /// [`Planner::plan_with_progress`], with the report's one-line summary beside it.
    pub fn plan_answer(
        &self,
        req: &PlanRequest,
        cancel: Option<Cancel>,
        progress: Option<Progress>,
    ) -> Result<PlanAnswer, PlannerError> {
        // Admission by compare-and-swap: a refused request never holds a slot, so a burst of
        // refusals cannot make an admissible request look over the limit.
        let max = self.cfg.max_concurrent;
        self.in_flight
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < max).then_some(n + 1)
            })
            .map_err(|_| PlannerError::Busy(max))?;
        let _guard = InFlight(&self.in_flight);
        // The wall-clock limit counts from here (after admission): the problem's setup (a Panda test
        // instance's first use builds it, about 30 ms; [`Planner::prepare`] builds them
        // beforehand) comes out of the search's share.
        let budget = self.budget(&req.budget, cancel, progress)?;
        self.with_problem(
            req,
            PlanJob {
                planner: self,
                req,
                budget: &budget,
            },
        )
    }

    /// Builds `domain`'s test-set problems now rather than on their first request (the
    /// Panda-Shelf's 100 test instances, about 30 ms each, on every core), so that no request
    /// spends its time limit on them. The other domains build their problems per request
    /// (microseconds) and have nothing to prepare. Returns how many problems this call built
    /// (those built already are kept). An unknown domain is a [`PlannerError::BadRequest`].
    pub fn prepare(&self, domain: &str) -> Result<usize, PlannerError> {
        let kind: DomainKind = domain
            .parse()
            .map_err(|e: crate::util::UnknownName| bad(&e.to_string()))?;
        Ok(self.problems.prepare(kind))
    }

    /// Replays the plan of `report` (what [`Planner::plan`] answered to `req`, possibly after
    /// a trip over the wire) through the request's domain: `Ok` when its first state is the
    /// request's start, every edge reproduces the reported state and cost, and the last state
    /// is a goal; otherwise a [`PlannerError::BadRequest`] saying where it fails. A client's
    /// check of a plan it was sent.
    pub fn verify(
        &self,
        req: &PlanRequest,
        report: &serde_json::Value,
    ) -> Result<(), PlannerError> {
        self.with_problem(req, VerifyJob { req, report })
    }

    /// Replays `actions` from the request's start (its `start`, else the instance's) through
    /// the request's domain, edge by edge, up to the first edge the domain refuses: what a
    /// closed-loop client needs to check whether the rest of a committed plan still works from
    /// the state it observes (plan commitment, as [`crate::replan::Commit::Track`] does in
    /// process). Errors: the request's own ([`PlannerError::BadRequest`],
    /// [`PlannerError::Domain`] for a start that cannot start a search), an action of the wrong
    /// length.
    pub fn simulate(
        &self,
        req: &PlanRequest,
        actions: &[Vec<f32>],
    ) -> Result<Simulation, PlannerError> {
        self.with_problem(req, SimulateJob { req, actions })
    }

    /// Builds the request's problem and hands it to `job`.
    fn with_problem<T, J>(&self, req: &PlanRequest, job: J) -> Result<T, PlannerError>
    where
        J: ProblemVisitor<Out = Result<T, PlannerError>>,
    {
        req.problem.visit(&self.problems, job)?
    }

    fn budget(
        &self,
        b: &BudgetSpec,
        cancel: Option<Cancel>,
        progress: Option<Progress>,
    ) -> Result<Budget, PlannerError> {
        let max = self.cfg.max_time_limit;
        let t = match b.time_limit_s {
            None => max,
            Some(t) if t.is_finite() && t >= 0.0 => {
                if t > max.as_secs_f64() {
                    return Err(bad(&format!(
                        "time_limit_s {t} exceeds this planner's limit of {} s",
                        max.as_secs_f64()
                    )));
                }
                Duration::from_secs_f64(t)
            }
            Some(t) => {
                return Err(bad(&format!(
                    "time_limit_s must be finite and >= 0, got {t}"
                )))
            }
        };
        Ok(Budget {
            max_edges: b.max_edges,
            max_expansions: b.max_expansions,
            time_limit: Some(t),
            since: Some(std::time::Instant::now()),
            cancel: Some(cancel.unwrap_or_default()),
            progress,
        })
    }

    /// Plans `spec`'s problem `domain` from `start` (its own when `None`) with the request's
    /// proposer: the domain's model, or the spec's hand-made proposer (built only then).
    fn run<S: ProblemSpec>(
        &self,
        req: &PlanRequest,
        spec: &S,
        domain: &S::Domain,
        start: Option<<S::Domain as Domain>::State>,
        budget: &Budget,
    ) -> Result<PlanAnswer, PlannerError> {
        let kind = req.problem.kind();
        let model = self.models.get(kind.name());
        let hand;
        let (proposer, card): (&dyn ProposerHandle, SearchDefaults) = match (req.proposer, model) {
            (ProposerChoice::Hand, _) | (ProposerChoice::Auto, None) => {
                hand = Locked::new(spec.hand_proposer(domain));
                (&hand, SearchDefaults::default())
            }
            (_, Some(m)) => (&m.dispatcher, m.card.clone()),
            (ProposerChoice::Model, None) => {
                return Err(bad(&format!("no model loaded for `{kind}`")))
            }
        };
        let mut base = serde_json::to_value(
            AlgoParams {
                w: S::DEFAULT_W,
                horizon: kind.default_horizon(),
                ..AlgoParams::default()
            }
            .with_card(&card),
        )
        .expect("params serialise");
        if let Some(p) = &req.params {
            let obj = p
                .as_object()
                .ok_or_else(|| bad("params must be an object"))?;
            for (k, v) in obj {
                if base.get(k).is_none() {
                    return Err(bad(&format!("unknown field `{k}` in params")));
                }
                base[k] = v.clone();
            }
        }
        let params: AlgoParams =
            serde_json::from_value(base).map_err(|e| bad(&format!("params: {e}")))?;
        // Upper bounds a service needs (the algorithms themselves refuse only zeros): a huge K
        // or beam would allocate inside one proposer call, which no time limit interrupts.
        for (name, v, max) in [
            ("threads", params.threads, 256),
            ("k", params.k, 1024),
            ("beam_width", params.beam_width, 1024),
            ("horizon", params.horizon, 10_000),
            ("widen", params.widen as usize, 64),
        ] {
            if self.cfg.cap_params && v > max {
                return Err(bad(&format!(
                    "params.{name} must be at most {max}, got {v}"
                )));
            }
        }
        let (mut report, summary) = match start {
            Some(s) => {
                let rooted = Rooted::new(domain, s)?;
                let r = run_algorithm(req.algorithm, &params, &rooted, proposer, budget)?;
                (report_json(&rooted, &r), report_summary(&rooted, &r))
            }
            None => {
                let r = run_algorithm(req.algorithm, &params, domain, proposer, budget)?;
                (report_json(domain, &r), report_summary(domain, &r))
            }
        };
        report["proposer"] = json!(proposer.name());
        Ok(PlanAnswer { report, summary })
    }
}

impl From<SearchError> for PlannerError {
    fn from(e: SearchError) -> Self {
        match e {
            SearchError::InvalidParameter { .. } => PlannerError::BadRequest(e.to_string()),
            SearchError::Domain(d) => PlannerError::Domain(d),
            other => PlannerError::Search(other),
        }
    }
}

/// A state of `S`'s domain from its [`Domain::state_to_vec`] layout.
fn parse<S: ProblemSpec>(v: &[f64]) -> Result<<S::Domain as Domain>::State, PlannerError> {
    S::parse_state(v).map_err(|e| bad(&e.to_string()))
}

impl From<SpecError> for PlannerError {
    fn from(e: SpecError) -> Self {
        match e {
            SpecError::Invalid(m) => PlannerError::BadRequest(m),
            SpecError::Field(f) => PlannerError::Field(f),
            SpecError::Domain(d) => PlannerError::Domain(d),
        }
    }
}

/// Plans a request's problem.
struct PlanJob<'a> {
    planner: &'a Planner,
    req: &'a PlanRequest,
    /// Its time limit counts from when the planner took the request (`since`).
    budget: &'a Budget,
}

impl ProblemVisitor for PlanJob<'_> {
    type Out = Result<PlanAnswer, PlannerError>;
    fn visit<S: ProblemSpec>(self, spec: &S, domain: &S::Domain) -> Self::Out {
        let start = self.req.start.as_deref().map(parse::<S>).transpose()?;
        self.planner.run(self.req, spec, domain, start, self.budget)
    }
}

/// What [`Planner::simulate`] found: the states reached (the start first), the cost of each
/// accepted edge, and where the replay stopped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Simulation {
    /// The start, then the successor of every accepted edge
    /// ([`crate::domain::Domain::state_to_vec`] layout).
    pub states: Vec<Vec<f64>>,
    /// Cost of each accepted edge.
    pub costs: Vec<f64>,
    /// The index of the first action the domain refused (`None`: all were accepted).
    pub refused_at: Option<usize>,
    /// The index into `states` of the first goal state (`None`: none is a goal).
    pub goal_at: Option<usize>,
    /// The domain's distance to the goal of every state in `states`.
    pub distance_to_goal: Vec<f64>,
}

/// Replays actions through a request's problem.
struct SimulateJob<'a> {
    req: &'a PlanRequest,
    actions: &'a [Vec<f32>],
}

impl ProblemVisitor for SimulateJob<'_> {
    type Out = Result<Simulation, PlannerError>;
    fn visit<S: ProblemSpec>(self, _spec: &S, domain: &S::Domain) -> Self::Out {
        let start = match self.req.start.as_deref() {
            Some(v) => parse::<S>(v)?,
            None => domain.start(),
        };
        domain.check_start(&start)?;
        let dim = domain.action_dim();
        let mut s = start;
        let mut out = Simulation {
            states: vec![domain.state_to_vec(&s)],
            costs: Vec::new(),
            refused_at: None,
            goal_at: domain.is_goal(&s).then_some(0),
            distance_to_goal: vec![domain.distance_to_goal(&s)],
        };
        for (i, a) in self.actions.iter().enumerate() {
            if a.len() != dim {
                return Err(bad(&format!(
                    "action {i} has {} values; the domain's actions have {dim}",
                    a.len()
                )));
            }
            let t = domain.evaluate(&s, a);
            if !t.valid {
                out.refused_at = Some(i);
                break;
            }
            s = t.next;
            out.costs.push(t.cost);
            out.states.push(domain.state_to_vec(&s));
            out.distance_to_goal.push(domain.distance_to_goal(&s));
            if out.goal_at.is_none() && domain.is_goal(&s) {
                out.goal_at = Some(out.states.len() - 1);
            }
        }
        Ok(out)
    }
}

/// Replays a report's plan through a request's problem.
struct VerifyJob<'a> {
    req: &'a PlanRequest,
    report: &'a serde_json::Value,
}

impl ProblemVisitor for VerifyJob<'_> {
    type Out = Result<(), PlannerError>;
    fn visit<S: ProblemSpec>(self, _spec: &S, domain: &S::Domain) -> Self::Out {
        let req = self.req;
        let p = &self.report["plan"];
        let states: Vec<Vec<f64>> = serde_json::from_value(p["states"].clone())
            .map_err(|e| bad(&format!("report plan.states: {e}")))?;
        let plan = crate::search::Plan {
            states: states
                .iter()
                .map(|v| parse::<S>(v))
                .collect::<Result<_, _>>()?,
            actions: serde_json::from_value(p["actions"].clone())
                .map_err(|e| bad(&format!("report plan.actions: {e}")))?,
            costs: serde_json::from_value(p["costs"].clone())
                .map_err(|e| bad(&format!("report plan.costs: {e}")))?,
        };
        let first = plan
            .states
            .first()
            .ok_or_else(|| bad("the report's plan has no states"))?;
        let check = |d: &dyn Fn() -> Result<f64, SearchError>, starts_at_start: bool| {
            if !starts_at_start {
                return Err(bad("the plan does not start at the request's start"));
            }
            d().map(|_| ())
                .map_err(|e| bad(&format!("the plan does not replay: {e}")))
        };
        // The plan's first state must be the start itself (to rounding), not merely in its
        // lattice cell: the replay runs from that state.
        let same = |a: Vec<f64>, b: Vec<f64>| {
            a.len() == b.len()
                && a.iter()
                    .zip(&b)
                    .all(|(x, y)| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0))
        };
        match req.start.as_deref() {
            Some(s) => {
                let rooted = Rooted::new(domain, parse::<S>(s)?)?;
                let ok = same(
                    rooted.state_to_vec(first),
                    rooted.state_to_vec(&rooted.start()),
                );
                check(&|| crate::search::verify_plan(&rooted, &plan), ok)
            }
            None => {
                let ok = same(
                    domain.state_to_vec(first),
                    domain.state_to_vec(&domain.start()),
                );
                check(&|| crate::search::verify_plan(domain, &plan), ok)
            }
        }
    }
}

fn bad(m: &str) -> PlannerError {
    PlannerError::BadRequest(m.to_string())
}
