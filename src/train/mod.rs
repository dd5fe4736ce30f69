//! SAC training in Burn (autodiff), so the shipped models are made by this crate, reproducibly.
//!
//! [`train`] is a run (`run::Run`): created fresh or resumed from its checkpoint, stepped one
//! vector step at a time, then finished (the model with its card, evaluated).
//!
//! * [`learner`]: the SAC update (twin Q with Polyak targets, automatic entropy tuning);
//! * [`replay`]: the replay buffer;
//! * [`tasks`]: what is trained on (instance distributions, held-out test sets, shaping);
//! * [`curves`]: the CSV log (the command line draws it as SVG);
//! * [`eval`]: single-rollout success on the test set and the critic's rank correlation with
//!   realised costs;
//! * [`demos`]: the demonstration file format, and [`collect_demos`] that fills one by search.
//!
//! Private to the trainer: `config` ([`TrainConfig`], [`TrainOptions`]), `run` (the `Run`),
//! `env` (the vector of environments and the reward rules), `checkpoint` ([`Progress`], fresh
//! and resumed starts), `distill` (the demonstration buffer and search distillation), `card`
//! (the model card and warm start), `collect` and `error`.
//!
//! ## Rewards that keep the critic a heuristic
//!
//! The reward is the negated step cost the search accumulates in `g` (the domain's
//! [`Transition::cost`](crate::domain::Transition)), the episode terminates at the goal, and an
//! invalid edge (collision, leaving the workspace) terminates it with `collision_cost`. The only
//! shaping is potential-based, `r + gamma * Phi(s') - Phi(s)` with `Phi(terminal) = 0`, which
//! keeps the optimal policy and makes the critic learn `Q - Phi(s)`; the model card records the
//! potential, the reward scale (`q_scale = 1 / reward_scale`) and the sign, and
//! [`NetworkProposer`](crate::policy::network::NetworkProposer) turns the network's output back
//! into a cost-to-go: `-(Q * q_scale) - Phi(obs)`. Q is discounted (`gamma` in the card), so it
//! approximates the realised cost from below on long horizons.
//!
//! A discounted cost-minimiser may prefer never reaching the goal: never finishing costs at most
//! `c / (1 - gamma)` for a per-step cost `c`, and nothing at all where the step cost vanishes with
//! the action (the Panda's joint-space length). So the Panda run adds a time cost
//! (`step_cost` per step, recorded in the card: its critic estimates cost plus that), and the
//! PushT run, whose pushes take 50-150 steps of cost 1-2, uses `gamma = 0.995`.

mod bar;
mod card;
mod checkpoint;
mod collect;
mod config;
pub mod curves;
pub mod demos;
mod distill;
mod env;
mod error;
pub mod eval;
pub mod learner;
pub mod replay;
mod run;
pub mod tasks;

pub use bar::{EvalLines, TrainProgress};
pub use card::{git_provenance, load_model, model_path};
pub use checkpoint::Progress;
pub use collect::{
    collect_demos, CollectConfig, CollectReport, DemoProposer, DemoStarts, ProposerFactory,
};
pub use config::{DistillConfig, TrainConfig, TrainOptions};
pub use curves::LogRow;
pub use env::{random_transitions, EnvCheckpoint, RngState};
pub use error::TrainError;
use run::Run;
pub use run::TrainSummary;

/// Trains a SAC model on `task`, writing the model (and its card), the log and checkpoints
/// under `opts.out`.
pub fn train<T: tasks::Task>(
    task: &T,
    cfg: &TrainConfig,
    opts: &TrainOptions,
) -> Result<TrainSummary, TrainError> {
    let mut run = Run::new(task, cfg, opts)?;
    while !run.is_done() {
        run.step()?;
    }
    run.finish()
}
