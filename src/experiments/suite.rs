//! The paper's experiments as one suite of runs: the list of runs, deterministic shards, a
//! resumable JSON-lines result file per directory, merging shard directories, and the report
//! (markdown table beside the paper's numbers, SVG plots; see [`super::report`]).
//!
//! A directory holds `manifest.json` (suite, instance count, shard, a fingerprint of the
//! suite's run list) and `results.jsonl` (one [`RunResult`] per line, appended and flushed as
//! each run ends). A rerun skips the runs already there; a half-written last line (a process
//! killed mid-write) is cut off and its run redone; a directory of another suite, instance count
//! or shard is refused, and nothing already written is rewritten.
//!
//! Shards: `i/n` (0-based, `i < n`) takes the runs whose position in the suite's list is `i`
//! modulo `n`; each shard is one process with its own directory (Slurm array task `i`,
//! Kubernetes indexed-Job completion index `i`), and [`merge`] joins them.

use super::closed_loop::{self, WorldChoice};
use crate::domain::panda::PandaDomain;
use crate::domain::pusht::{PushTDomain, Variant};
use crate::domain::{DomainKind, MotionPrimitives};
use crate::models;
use crate::policy::backend::BackendChoice;
use crate::policy::dispatch::{Dispatcher, DispatcherConfig};
use crate::policy::ProposerHandle;
use crate::replan::ReplanConfig;
use crate::search::Budget;
use crate::search::{run_algorithm, AlgoParams, Algorithm};
use crate::train::tasks::{PandaShelfTask, PushTTask, Task};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The result-file format's name and version (in every manifest).
pub const FORMAT: &str = "pachs-experiments";
/// The result-file format's version.
pub const FORMAT_VERSION: u32 = 1;

/// Why a suite could not run, merge or report.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// A shard that is not `i/n` with `i < n`.
    #[error("malformed shard `{0}`: expected i/n with 0 <= i < n (e.g. 0/4)")]
    BadShard(String),
    /// An unknown suite name.
    #[error("unknown suite `{0}` (paper, quick)")]
    UnknownSuite(String),
    /// An option out of range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// The directory holds another suite's (or shard's) results.
    #[error("{dir} holds results of {found}, not of {expected}: use another directory")]
    OtherSuite {
        /// The directory.
        dir: String,
        /// What its manifest says.
        found: String,
        /// What this run is.
        expected: String,
    },
    /// A result line that is complete but not a result (or of no run of this suite).
    #[error("{file}, line {line}: {reason}")]
    Malformed {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A directory with no `manifest.json` where a suite directory was expected.
    #[error("{0} is not a suite directory (no manifest.json)")]
    NotASuiteDir(String),
    /// A model could not be loaded.
    #[error("model: {0}")]
    Model(String),
    /// A run failed to start (bad parameters, proposer error).
    #[error("run {id}: {reason}")]
    Run {
        /// The run.
        id: String,
        /// Why.
        reason: String,
    },
    /// Reading or writing the directory failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SuiteError + '_ {
    move |source| SuiteError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// A deterministic shard of a suite: runs at positions `index`, `index + count`, ...
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based index.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole suite.
    pub const ALL: Shard = Shard { index: 0, count: 1 };
}

impl std::str::FromStr for Shard {
    type Err = SuiteError;
    fn from_str(s: &str) -> Result<Self, SuiteError> {
        let bad = || SuiteError::BadShard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (i, n): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if n == 0 || i >= n {
            return Err(bad());
        }
        Ok(Shard { index: i, count: n })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Open loop (one search, its plan judged) or closed loop (plan, execute, replan).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "kebab-case")]
pub enum Mode {
    /// One search with an edge budget.
    Open {
        /// Edge budget.
        budget_edges: u64,
    },
    /// The closed loop in the perturbed execution world.
    Closed {
        /// Wall-clock budget per plan, seconds.
        budget_s: f64,
        /// Edge budget per plan (deterministic suites).
        plan_edges: Option<u64>,
        /// Actions executed per plan.
        horizon: usize,
        /// Most actions per episode.
        max_actions: usize,
        /// The execution world ([`WorldChoice`]'s name; results written before worlds were
        /// named ran `perturbed`).
        #[serde(default = "first_world")]
        world: String,
    },
}

/// The world of closed-loop results written before the suite named its world.
fn first_world() -> String {
    "perturbed".into()
}

/// One run of a suite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Which table or plot the run belongs to: `open`, `closed` or `sweep`.
    pub table: String,
    /// `panda-shelf` or `pusht`.
    pub domain: String,
    /// `shelf` (Panda), `fixed`, `random`, `obstacles` (PushT).
    pub variant: String,
    /// Test-set index.
    pub instance: u64,
    /// The algorithm.
    pub algorithm: Algorithm,
    /// Open or closed loop, with its budget.
    #[serde(flatten)]
    pub mode: Mode,
    /// Search threads.
    pub threads: usize,
}

impl RunSpec {
    /// The run's stable identity (the resume key).
    pub fn id(&self) -> String {
        let budget = match &self.mode {
            Mode::Open { budget_edges } => format!("e{budget_edges}"),
            Mode::Closed {
                budget_s,
                plan_edges,
                horizon,
                world,
                ..
            } => format!(
                "s{budget_s}-e{}-h{horizon}-w{world}",
                plan_edges.unwrap_or(0)
            ),
        };
        // The sweep's runs at the open-loop budget are the open-loop runs themselves.
        let table = if self.table == "sweep" {
            "open"
        } else {
            &self.table
        };
        format!(
            "{table}/{}/{}/{}/{budget}/t{}/{}",
            self.domain,
            self.variant,
            self.algorithm.name(),
            self.threads,
            self.instance
        )
    }
}

/// A suite: its name, instance count and runs, in a fixed order.
#[derive(Clone, Debug)]
pub struct Suite {
    /// `paper` or `quick`.
    pub name: String,
    /// Test instances per cell.
    pub instances: usize,
    /// Search threads of every run.
    pub threads: usize,
    /// The runs (no two with the same id).
    pub runs: Vec<RunSpec>,
    /// The closed-loop runs' execution world ([`Suite::with_world`]).
    pub world: String,
    /// The tables and algorithms kept ([`Suite::only`]; empty: all).
    pub only: Vec<String>,
}

/// The closed-loop world of a suite unless `--world` names another.
pub const DEFAULT_WORLD: &str = "maniskill";

/// The edge budgets of the success-vs-budget sweep (log-spaced; the last is the open loop's).
pub const PAPER_SWEEP: [u64; 5] = [1_000, 3_000, 10_000, 30_000, 100_000];

impl Suite {
    /// The suite `name` with `instances` per cell (default: 100 for `paper`, 2 for `quick`)
    /// and `threads` per search.
    ///
    /// `paper`: open loop at 100k edges for every algorithm on Panda-Shelf and PushT fixed /
    /// random / obstacles; closed loop (3 s per plan, 10 actions) for PACHS, parallel and single
    /// rollout on the three PushT variants; the success-vs-budget sweep on PushT obstacles for
    /// every algorithm at [`PAPER_SWEEP`]. `quick`: the same shape at small budgets with edge
    /// budgets for the closed loop too (so that one thread and fixed seeds repeat exactly),
    /// for the tests.
    pub fn new(name: &str, instances: Option<usize>, threads: usize) -> Result<Suite, SuiteError> {
        if threads == 0 {
            return Err(SuiteError::InvalidOption("threads must be positive".into()));
        }
        let (n, open, sweep, closed, algos, closed_algos): (
            usize,
            u64,
            Vec<u64>,
            Mode,
            Vec<Algorithm>,
            Vec<Algorithm>,
        ) = match name {
            "paper" => (
                100,
                100_000,
                PAPER_SWEEP.to_vec(),
                Mode::Closed {
                    budget_s: 3.0,
                    plan_edges: None,
                    horizon: 10,
                    max_actions: 300,
                    world: DEFAULT_WORLD.into(),
                },
                Algorithm::ALL.to_vec(),
                vec![
                    Algorithm::Pachs,
                    Algorithm::ParallelRollout,
                    Algorithm::SingleRollout,
                ],
            ),
            "quick" => (
                2,
                1_000,
                vec![300, 1_000],
                Mode::Closed {
                    budget_s: 30.0,
                    plan_edges: Some(300),
                    horizon: 10,
                    max_actions: 40,
                    world: DEFAULT_WORLD.into(),
                },
                vec![Algorithm::Pachs, Algorithm::SingleRollout, Algorithm::Epase],
                vec![Algorithm::Pachs, Algorithm::SingleRollout],
            ),
            other => return Err(SuiteError::UnknownSuite(other.into())),
        };
        let n = instances.unwrap_or(n);
        if n == 0 {
            return Err(SuiteError::InvalidOption(
                "instances must be positive".into(),
            ));
        }
        let mut runs = Vec::new();
        let cells: [(&str, &str); 4] = [
            ("panda-shelf", "shelf"),
            ("pusht", "fixed"),
            ("pusht", "random"),
            ("pusht", "obstacles"),
        ];
        let spec =
            |table: &str, domain: &str, variant: &str, i: u64, a: Algorithm, mode: Mode| RunSpec {
                table: table.into(),
                domain: domain.into(),
                variant: variant.into(),
                instance: i,
                algorithm: a,
                mode,
                threads,
            };
        for (domain, variant) in cells {
            for &a in &algos {
                for i in 0..n as u64 {
                    runs.push(spec(
                        "open",
                        domain,
                        variant,
                        i,
                        a,
                        Mode::Open { budget_edges: open },
                    ));
                }
            }
        }
        // Closed loop on every cell: PushT in the named world, Panda-Shelf in its joint-noise
        // world (what every non-`none` world means there).
        for (domain, variant) in &cells {
            for &a in &closed_algos {
                for i in 0..n as u64 {
                    runs.push(spec("closed", domain, variant, i, a, closed.clone()));
                }
            }
        }
        for &b in sweep.iter().filter(|&&b| b != open) {
            for &a in &algos {
                for i in 0..n as u64 {
                    runs.push(spec(
                        "sweep",
                        "pusht",
                        "obstacles",
                        i,
                        a,
                        Mode::Open { budget_edges: b },
                    ));
                }
            }
        }
        Ok(Suite {
            name: name.into(),
            instances: n,
            threads,
            runs,
            world: DEFAULT_WORLD.into(),
            only: Vec::new(),
        })
    }

    /// The suite with its closed-loop runs in `world` (a [`WorldChoice`] preset name: `none`,
    /// `maniskill`, the default, `harsh` or `perturbed`); the world is part of each run's id.
    pub fn with_world(mut self, world: &str) -> Result<Suite, SuiteError> {
        let w: WorldChoice = world.parse().map_err(SuiteError::InvalidOption)?;
        for r in &mut self.runs {
            if let Mode::Closed { world, .. } = &mut r.mode {
                *world = w.name().into();
            }
        }
        self.world = w.name().into();
        Ok(self)
    }

    /// The suite cut to the runs whose table (`open`, `closed`, `sweep`), variant (`shelf`,
    /// `fixed`, `random`, `obstacles`) or algorithm is named in `only` (each kind filters when
    /// named: `closed,fixed,pachs` is PACHS's closed-loop runs on the fixed goal); an unknown
    /// name is refused. Recorded in the manifest.
    pub fn only(mut self, only: &[String]) -> Result<Suite, SuiteError> {
        let tables = ["open", "closed", "sweep"];
        let variants = ["shelf", "fixed", "random", "obstacles"];
        for o in only {
            if !tables.contains(&o.as_str())
                && !variants.contains(&o.as_str())
                && o.parse::<Algorithm>().is_err()
            {
                return Err(SuiteError::InvalidOption(format!(
                    "--only `{o}` is neither a table (open, closed, sweep), a variant (shelf, fixed, random, obstacles) nor an algorithm"
                )));
            }
        }
        let named = |kind: &[&str]| -> Vec<&String> {
            only.iter().filter(|o| kind.contains(&o.as_str())).collect()
        };
        let (t, v) = (named(&tables), named(&variants));
        let a: Vec<&String> = only
            .iter()
            .filter(|o| o.parse::<Algorithm>().is_ok())
            .collect();
        self.runs.retain(|r| {
            (t.is_empty() || t.iter().any(|x| **x == r.table))
                && (v.is_empty() || v.iter().any(|x| **x == r.variant))
                && (a.is_empty() || a.iter().any(|x| **x == r.algorithm.name()))
        });
        if self.runs.is_empty() {
            return Err(SuiteError::InvalidOption(format!(
                "--only {only:?} keeps no run of suite `{}`",
                self.name
            )));
        }
        self.only = only.to_vec();
        Ok(self)
    }

    /// The runs of `shard`, in suite order.
    pub fn shard(&self, shard: Shard) -> Vec<&RunSpec> {
        self.runs
            .iter()
            .enumerate()
            .filter(|(k, _)| k % shard.count == shard.index)
            .map(|(_, r)| r)
            .collect()
    }

    /// A fingerprint of the run list (FNV-1a over the ids), so that a directory of a suite
    /// whose definition changed is not mixed with new results.
    pub fn fingerprint(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for r in &self.runs {
            for b in r.id().bytes().chain(std::iter::once(b'\n')) {
                h ^= b as u64;
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
        format!("{h:016x}")
    }
}

/// FNV-1a, 64 bits.
fn fnv(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A directory's `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub version: u32,
    /// The suite's name.
    pub suite: String,
    /// Instances per cell.
    pub instances: usize,
    /// Threads per search.
    pub threads: usize,
    /// The shard (`None`: the whole suite, e.g. after a merge).
    pub shard: Option<Shard>,
    /// [`Suite::fingerprint`].
    pub fingerprint: String,
    /// The closed-loop world ([`Suite::world`]; absent in manifests written before it was
    /// named: `perturbed`).
    #[serde(default = "first_world")]
    pub world: String,
    /// [`Suite::only`] (absent: every run).
    #[serde(default)]
    pub only: Vec<String>,
    /// The weights of each domain: path and an FNV-1a hash of the file (a rerun with another
    /// model is refused).
    #[serde(default)]
    pub models: std::collections::BTreeMap<String, String>,
}

impl Manifest {
    fn of(suite: &Suite, shard: Option<Shard>, ctx: &RunContext) -> Manifest {
        let models = crate::domain::DomainKind::ALL
            .into_iter()
            .filter(|d| d.shipped_model().is_some())
            .map(|d| d.name())
            .filter_map(|d| {
                let path = ctx
                    .weights
                    .get(d)
                    .cloned()
                    .or_else(|| models::shipped_for(d))?;
                let hash = std::fs::read(&path).map_or(0, |b| fnv(&b));
                Some((d.to_string(), format!("{} {hash:016x}", path.display())))
            })
            .collect();
        Manifest {
            models,
            format: FORMAT.into(),
            version: FORMAT_VERSION,
            suite: suite.name.clone(),
            instances: suite.instances,
            threads: suite.threads,
            shard,
            fingerprint: suite.fingerprint(),
            world: suite.world.clone(),
            only: suite.only.clone(),
        }
    }

    fn describe(&self) -> String {
        format!(
            "suite `{}` ({} instances, {} threads, world {}, only {:?}, shard {}, models {:?})",
            self.suite,
            self.instances,
            self.threads,
            self.world,
            self.only,
            self.shard.map_or("all".into(), |s| s.to_string()),
            self.models
        )
    }

    /// Reads `dir/manifest.json` (`None` when absent).
    pub fn load(dir: &Path) -> Result<Option<Manifest>, SuiteError> {
        let path = dir.join("manifest.json");
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| SuiteError::Malformed {
            file: path.display().to_string(),
            line: 1,
            reason: format!("not a {FORMAT} manifest: {e}"),
        })?;
        if m.format != FORMAT || m.version != FORMAT_VERSION {
            return Err(SuiteError::Malformed {
                file: path.display().to_string(),
                line: 1,
                reason: format!(
                    "format {} v{}, expected {FORMAT} v{FORMAT_VERSION}",
                    m.format, m.version
                ),
            });
        }
        Ok(Some(m))
    }
}

/// One line of `results.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The suite.
    pub suite: String,
    /// [`RunSpec::id`].
    pub id: String,
    /// The run.
    #[serde(flatten)]
    pub spec: RunSpec,
    /// The search's status (open loop) or how the episode ended (closed loop).
    pub status: String,
    /// Solved (open loop: a plan replayed to the goal; closed loop: the goal reached in the
    /// execution world).
    pub success: bool,
    /// Cost of the plan (open) or of the executed actions (closed).
    pub cost: f64,
    /// Steps of the plan (open) or actions executed (closed).
    pub steps: usize,
    /// Planning wall time, seconds (closed loop: summed over plans).
    pub planning_time_s: f64,
    /// Planning time of each plan (closed loop only).
    #[serde(default)]
    pub plan_times_s: Vec<f64>,
    /// Searches run (1 in open loop).
    pub plans: usize,
    /// Closed loop: plans kept by re-simulating their rest from a drifted state
    /// (`EpisodeReport::repairs`).
    #[serde(default)]
    pub repairs: usize,
    /// Closed loop: how much each new plan is shorter than the last per executed action
    /// (`EpisodeReport::plan_decrease_per_action`).
    #[serde(default)]
    pub plan_decrease_per_action: Option<f64>,
    /// Expansions (summed over plans).
    pub expansions: u64,
    /// Edges evaluated (summed over plans).
    pub edges_evaluated: u64,
    /// The dispatcher's mean batch during the run (`None`: no network).
    pub mean_batch: Option<f64>,
    /// The planning domain's distance to goal at the end.
    pub final_distance: f64,
    /// Seed of the run's searches (and of the execution noise).
    pub seed: u64,
    /// The algorithm settings.
    pub settings: AlgoParams,
    /// The machine.
    pub machine: String,
}

impl RunResult {
    /// The outcome fields that must repeat exactly for one thread and fixed seeds (timings
    /// and the machine excluded).
    pub fn outcome_key(&self) -> (String, String, bool, u64, usize, usize, u64, u64) {
        (
            self.id.clone(),
            self.status.clone(),
            self.success,
            self.cost.to_bits(),
            self.steps,
            self.plans,
            self.expansions,
            self.edges_evaluated,
        )
    }
}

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

/// What [`run`] did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// Runs in the shard.
    pub runs: usize,
    /// Already in the directory (skipped).
    pub skipped: usize,
    /// Run now.
    pub ran: usize,
    /// A half-written line was found and cut off (its run redone).
    pub repaired_half_line: bool,
}

/// Reads `results.jsonl` of `dir`: the complete lines' results and the byte length of the
/// complete part (a trailing partial line is not counted).
pub fn read_results(dir: &Path) -> Result<(Vec<RunResult>, u64, bool), SuiteError> {
    let path = dir.join("results.jsonl");
    if !path.exists() {
        return Ok((Vec::new(), 0, false));
    }
    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
    let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    let partial = complete < bytes.len();
    let text = std::str::from_utf8(&bytes[..complete]).map_err(|e| SuiteError::Malformed {
        file: path.display().to_string(),
        line: 0,
        reason: format!("not UTF-8: {e}"),
    })?;
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let r: RunResult = serde_json::from_str(line).map_err(|e| SuiteError::Malformed {
            file: path.display().to_string(),
            line: k + 1,
            reason: e.to_string(),
        })?;
        out.push(r);
    }
    Ok((out, complete as u64, partial))
}

/// The proposers of a run: one dispatcher per domain, loaded on first use.
struct Models {
    ctx: RunContext,
    loaded: HashMap<String, Dispatcher>,
}

impl Models {
    fn get(&mut self, domain: &str) -> Result<&Dispatcher, SuiteError> {
        if !self.loaded.contains_key(domain) {
            let path = match self.ctx.weights.get(domain) {
                Some(p) => p.clone(),
                None => models::shipped_for(domain)
                    .ok_or_else(|| SuiteError::Model(format!("no shipped weights for {domain}")))?,
            };
            models::check_model_for(&path, domain).map_err(SuiteError::Model)?;
            let card = models::card_search(Some(&path));
            let d = models::network_dispatcher(
                &path,
                card.std_scale,
                self.ctx.backend,
                DispatcherConfig::default(),
            )
            .map_err(SuiteError::Model)?;
            self.loaded.insert(domain.to_string(), d);
        }
        Ok(&self.loaded[domain])
    }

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
            w: crate::policy::weights::MODEL_W,
            seed: spec.instance,
            horizon: crate::domain::default_horizon(&spec.domain),
            ..AlgoParams::default()
        }
        .with_card(&card)
    }
}

/// Test sets, built once per (domain, variant).
#[derive(Default)]
struct Instances {
    panda: Vec<PandaDomain>,
    pusht: HashMap<String, Vec<PushTDomain>>,
}

impl Instances {
    fn panda(&mut self, n: usize) -> &[PandaDomain] {
        if self.panda.len() < n {
            self.panda = PandaShelfTask::default().test_set(n);
        }
        &self.panda
    }
    fn pusht(&mut self, variant: &str, n: usize) -> Result<&[PushTDomain], String> {
        let v: Variant = variant.parse()?;
        let e = self.pusht.entry(variant.to_string()).or_default();
        if e.len() < n {
            *e = PushTTask::new(v).test_set(n);
        }
        Ok(e)
    }
}

/// Runs one spec.
fn execute(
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
    let kind: DomainKind = spec.domain.parse().map_err(err)?;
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
            let set = instances.pusht(&spec.variant, n).map_err(err)?;
            let d = set
                .get(spec.instance as usize)
                .ok_or_else(|| err("no such instance".into()))?;
            one(spec, d, proposer, &params, closed_loop::pusht_world)
        }
    }
    .map_err(err)?;
    let used = proposer.stats().since(&before);
    res.mean_batch = (used.submissions > 0).then(|| used.mean_batch());
    res.suite = suite.into();
    res.machine = machine.into();
    Ok(res)
}

fn one<D: MotionPrimitives>(
    spec: &RunSpec,
    domain: &D,
    proposer: &dyn ProposerHandle,
    params: &AlgoParams,
    world: impl Fn(
        &WorldChoice,
        u64,
    ) -> Result<Box<dyn crate::domain::execution::ExecutionWorld<D>>, String>,
) -> Result<RunResult, String> {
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
            )
            .map_err(|e| e.to_string())?;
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
                closed_loop::episode(domain, w.as_mut(), spec.algorithm, params, proposer, &cfg)
                    .map_err(|e| e.to_string())?;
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

/// Runs `shard` of `suite` into `dir` (created if needed), skipping the runs already there;
/// `progress` is called after each run with (done, total).
pub fn run(
    suite: &Suite,
    shard: Shard,
    dir: &Path,
    ctx: &RunContext,
    mut progress: impl FnMut(usize, usize, &RunResult),
) -> Result<RunSummary, SuiteError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let manifest = Manifest::of(suite, Some(shard), ctx);
    match Manifest::load(dir)? {
        Some(m) if m != manifest => {
            return Err(SuiteError::OtherSuite {
                dir: dir.display().to_string(),
                found: m.describe(),
                expected: manifest.describe(),
            })
        }
        Some(_) => {}
        None => {
            if dir.join("results.jsonl").exists() {
                return Err(SuiteError::OtherSuite {
                    dir: dir.display().to_string(),
                    found: "results without a manifest".into(),
                    expected: manifest.describe(),
                });
            }
            let path = dir.join("manifest.json");
            let text = serde_json::to_string_pretty(&manifest).expect("manifest");
            write_atomic(&path, text.as_bytes())?;
        }
    }
    let runs = suite.shard(shard);
    let wanted: HashSet<String> = runs.iter().map(|r| r.id()).collect();
    let (done, complete_len, partial) = read_results(dir)?;
    let path = dir.join("results.jsonl");
    let mut have = HashSet::new();
    for (k, r) in done.iter().enumerate() {
        if !wanted.contains(&r.id) || r.suite != suite.name {
            return Err(SuiteError::Malformed {
                file: path.display().to_string(),
                line: k + 1,
                reason: format!(
                    "run `{}` is not in shard {shard} of suite `{}`",
                    r.id, suite.name
                ),
            });
        }
        have.insert(r.id.clone());
    }
    if partial {
        // A run killed mid-write: cut its half line off (it is redone below).
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(io_err(&path))?;
        f.set_len(complete_len).map_err(io_err(&path))?;
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(io_err(&path))?;
    let todo: Vec<&RunSpec> = runs
        .iter()
        .copied()
        .filter(|r| !have.contains(&r.id()))
        .collect();
    let machine = models::machine_description();
    let mut models = Models {
        ctx: ctx.clone(),
        loaded: HashMap::new(),
    };
    let mut instances = Instances::default();
    let total = runs.len();
    let mut finished = have.len();
    for spec in &todo {
        let r = execute(
            &suite.name,
            spec,
            &mut models,
            &mut instances,
            suite.instances,
            &machine,
        )?;
        let mut line = serde_json::to_string(&r).expect("result");
        line.push('\n');
        file.write_all(line.as_bytes()).map_err(io_err(&path))?;
        file.flush().map_err(io_err(&path))?;
        finished += 1;
        progress(finished, total, &r);
    }
    Ok(RunSummary {
        runs: total,
        skipped: have.len(),
        ran: todo.len(),
        repaired_half_line: partial,
    })
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SuiteError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// What [`merge`] did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MergeSummary {
    /// Results written.
    pub results: usize,
    /// Runs of the suite with no result in any shard.
    pub missing: usize,
}

/// Joins shard directories of one suite into `out` (which must not hold results yet): results
/// in suite order, a manifest for the whole suite.
pub fn merge(shards: &[PathBuf], out: &Path) -> Result<MergeSummary, SuiteError> {
    if shards.is_empty() {
        return Err(SuiteError::InvalidOption(
            "no shard directories given".into(),
        ));
    }
    if out.join("results.jsonl").exists() || out.join("manifest.json").exists() {
        return Err(SuiteError::InvalidOption(format!(
            "{} already holds results: merge into a new directory",
            out.display()
        )));
    }
    let mut first: Option<Manifest> = None;
    let mut seen_shards = HashSet::new();
    let mut by_id: HashMap<String, RunResult> = HashMap::new();
    for dir in shards {
        let m = Manifest::load(dir)?
            .ok_or_else(|| SuiteError::NotASuiteDir(dir.display().to_string()))?;
        if let Some(f) = &first {
            let same = Manifest {
                shard: m.shard,
                ..f.clone()
            };
            if same != m {
                return Err(SuiteError::OtherSuite {
                    dir: dir.display().to_string(),
                    found: m.describe(),
                    expected: f.describe(),
                });
            }
        }
        if let (Some(f), Some(a), Some(b)) = (&first, first.as_ref().and_then(|f| f.shard), m.shard)
        {
            if a.count != b.count {
                return Err(SuiteError::OtherSuite {
                    dir: dir.display().to_string(),
                    found: m.describe(),
                    expected: format!("a shard of {} like {}", a.count, f.describe()),
                });
            }
        }
        if !seen_shards.insert(m.shard) {
            return Err(SuiteError::InvalidOption(format!(
                "shard {} given twice ({})",
                m.shard.map_or("all".into(), |s| s.to_string()),
                dir.display()
            )));
        }
        for r in read_results(dir)?.0 {
            if by_id.insert(r.id.clone(), r).is_some() {
                return Err(SuiteError::InvalidOption(format!(
                    "a run appears in two shard directories ({})",
                    dir.display()
                )));
            }
        }
        first.get_or_insert(m);
    }
    let m = first.expect("at least one shard");
    let mut suite = Suite::new(&m.suite, Some(m.instances), m.threads)?.with_world(&m.world)?;
    if !m.only.is_empty() {
        suite = suite.only(&m.only)?;
    }
    if suite.fingerprint() != m.fingerprint {
        return Err(SuiteError::OtherSuite {
            dir: shards[0].display().to_string(),
            found: format!("suite `{}` as defined by another version", m.suite),
            expected: format!("suite `{}` of this build", m.suite),
        });
    }
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let mut text = String::new();
    let mut written = 0;
    let mut missing = 0;
    for spec in &suite.runs {
        match by_id.get(&spec.id()) {
            Some(r) => {
                text.push_str(&serde_json::to_string(r).expect("result"));
                text.push('\n');
                written += 1;
            }
            None => missing += 1,
        }
    }
    write_atomic(&out.join("results.jsonl"), text.as_bytes())?;
    let manifest = Manifest { shard: None, ..m };
    write_atomic(
        &out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)
            .expect("manifest")
            .as_bytes(),
    )?;
    Ok(MergeSummary {
        results: written,
        missing,
    })
}

/// How long a suite's runs took, seconds (planning time summed), for reports.
pub fn total_planning_time(results: &[RunResult]) -> Duration {
    Duration::from_secs_f64(results.iter().map(|r| r.planning_time_s).sum())
}
