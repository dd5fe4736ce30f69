//! The suites by name (`paper`, `quick`): their run lists, cut by world, by `--only` and by
//! shard, and the run list's fingerprint.

use super::spec::{Mode, RunSpec, Shard};
use super::SuiteError;
use crate::experiments::closed_loop::WorldChoice;
use pachs::search::Algorithm;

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
        let w: WorldChoice = world
            .parse()
            .map_err(|e: pachs::util::UnknownName| SuiteError::InvalidOption(e.to_string()))?;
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
        let mut h = pachs::util::Fnv1a::new();
        for r in &self.runs {
            h.write(r.id().as_bytes()).write(b"\n");
        }
        format!("{:016x}", h.finish())
    }
}
