//! # pachs — Parallel Actor-Critic Heuristic Search
//!
//! Most actor-critic models are deployed as one-step predictors and their critic is thrown
//! away. PACHS keeps both: the actor proposes a batch of actions for a state, the critic's
//! `Q(s, a)` (trained on negated costs, so a cost-to-go) ranks them, and a parallel best-first
//! search over edges decides which state-action pair to simulate next, with priority
//! `f = g(s) + w * Q(s, a)`. Edge evaluation (physics, collision checks) runs with no lock held
//! on many threads.
//!
//! The crate is layered (see `docs/architecture.md`): [`domain`] (what a state is, how an edge is
//! evaluated: the toy domain, Panda-Shelf on parry-checked spheres, PushT on rapier2d),
//! [`policy`] (where actions and cost-to-go estimates come from: hand-made proposers, and the
//! Burn SAC actor and twin critic with their weights, from safetensors or PyTorch checkpoints,
//! and backends, and [`policy::dispatch`], the thread that owns a proposer and folds many
//! workers' requests into batched calls), [`search`] (the algorithm registry and the
//! algorithms, which know only the [`domain::Domain`] and [`policy::ProposerHandle`] traits), and
//! [`train`] (SAC in Burn with autodiff, which made the models shipped in `weights/`). On top:
//! [`planner`] (a long-lived [`planner::Planner`] owning the models, one shared dispatcher per
//! model, `plan` from any thread), [`replan`] (closed-loop execution in an
//! [`domain::execution::ExecutionWorld`] that need not be the planning model), [`render`]
//! (plans drawn as SVG),
//! `serve` (the HTTP service on a planner, behind the default `serve` feature). The `pachs`
//! command line, its benches and the experiment runner (the paper's suites, sharded and
//! resumable, and their reports) are a separate crate of the workspace, `pachs-cli` (`cli/`),
//! so that a controller embedding this library builds none of clap, indicatif or plotters.
//!
//! ## Example
//!
//! Plan on the toy domain (a point among discs) with its hand-made proposer:
//!
//! ```
//! use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
//! use pachs::policy::Locked;
//! use pachs::search::{pachs::{Pachs, PachsConfig}, verify_plan, Budget};
//!
//! let domain = ToyDomain::new(ToyConfig::wall_with_gap())?;
//! let proposer = Locked::new(ToyProposer::for_domain(&domain));
//! let planner = Pachs::new(PachsConfig { threads: 2, k: 8, w: 2.0, seed: 7, ..PachsConfig::default() })?;
//! let report = planner.plan(&domain, &proposer, &Budget::edges(20_000))?;
//!
//! assert!(report.outcome.is_solved());
//! let plan = report.outcome.plan();
//! // Solved plans were already replayed through the domain; replaying again gives the cost.
//! assert!((verify_plan(&domain, plan)? - plan.cost()).abs() < 1e-9);
//! println!("cost {:.2} in {} steps, {} edges evaluated", plan.cost(), plan.steps(), report.stats.edges_evaluated);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod domain;
pub mod models;
pub mod planner;
pub mod policy;
pub mod problem;
pub mod render;
pub mod replan;
pub mod search;
#[cfg(feature = "serve")]
pub mod serve;
pub mod train;
pub mod util;

pub use domain::{Domain, MotionPrimitives, StateKey, Transition};
pub use policy::{Proposer, ProposerHandle};
pub use search::{Budget, Cancel, Outcome, Plan, SearchError, SearchReport, Stats, Status};
