//! The `pachs` command line: parses the arguments and hands each subcommand to its module in
//! [`pachs_cli::cmd`].

/// mimalloc keeps freed memory for reuse; glibc's malloc hands large blocks (the networks'
/// activations, megabytes at a few hundred states) back to the OS, and the next forward then
/// page-faults them in again: under glibc, a 16384x256x256 matmul on flex took twice as long
/// (`cargo run --release --example matmul_probe`). A library cannot pick the allocator, so
/// embedders should do the same (docs/networks.md, "CPU speed").
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Parser, Subcommand};
use pachs_cli::cmd;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "pachs",
    version,
    about = "Parallel Actor-Critic Heuristic Search: make trained robot policies plan"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
#[allow(clippy::large_enum_variant)]
enum Command {
    /// Plan one instance of every domain with the best proposer available and say what happened.
    Demo,
    /// Plan one instance with one algorithm.
    Plan(cmd::plan::PlanArgs),
    /// The Panda arm: forward kinematics and collision checks.
    Panda {
        #[command(subcommand)]
        which: cmd::domains::PandaCommand,
    },
    /// PushT geometry.
    Pusht {
        #[command(subcommand)]
        which: cmd::domains::PushtCommand,
    },
    /// Draw plans as SVG. toy: PACHS, ePA*SE and the single rollout on one instance; panda-shelf:
    /// three orthographic views of a PACHS plan.
    Render(cmd::domains::RenderArgs),
    /// Print a model's mean action, log-std, and Q1/Q2 for an observation (and an action).
    Inspect(cmd::inspect::InspectArgs),
    /// Collect demonstrations: PACHS on training instances (never test ids) with the hand-made
    /// proposer or a trained model; every solved plan, replayed, into a `pachs-demos` file that
    /// `pachs train` takes (config field `demos`).
    Demos(cmd::train::DemosArgs),
    /// Train a SAC model (Burn, autodiff) on a domain; writes model.safetensors + card, log.csv,
    /// curves.svg and a resumable checkpoint under --out.
    Train(cmd::train::TrainArgs),
    /// Rebuild a shipped model from the repository alone: check a recipe (recipes/*.json: every
    /// input tracked in git or made by an earlier step), run it, or edit a model card.
    Recipe {
        #[command(subcommand)]
        which: cmd::recipe::RecipeCommand,
    },
    /// Redraw a training log's curves (return and success against steps) as SVG.
    Curves(cmd::train::CurvesArgs),
    /// Evaluate a model: the actor's single rollout (mean action) on the fixed test instances,
    /// and the critic's Spearman correlation with realised costs.
    Eval(cmd::train::EvalArgs),
    /// Closed loop: plan under a wall-clock budget, execute the first actions in an execution
    /// world that is not the planning model, observe, replan; until success or a limit.
    ClosedLoop(cmd::experiments::ClosedLoopArgs),
    /// The paper's experiments: run a suite (sharded, resumable), merge shards, report.
    Experiments {
        #[command(subcommand)]
        which: cmd::experiments::ExperimentsCommand,
    },
    /// The HTTP planning service on one long-lived planner: POST /v1/plan, DELETE
    /// /v1/plan/{id}, GET /healthz, GET /metrics (Prometheus); stops on SIGTERM.
    #[cfg(feature = "serve")]
    Serve(cmd::serve::ServeArgs),
    /// Benchmarks that print JSON.
    Bench {
        #[command(subcommand)]
        which: cmd::bench::BenchCommand,
    },
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Demo => cmd::plan::demo(),
        Command::Plan(a) => cmd::plan::plan(a),
        Command::Panda { which } => cmd::domains::panda_cmd(which),
        Command::Pusht { which } => cmd::domains::pusht_cmd(which),
        Command::Render(a) => cmd::domains::render_cmd(&a),
        Command::Inspect(a) => cmd::inspect::run(&a),
        Command::Demos(a) => cmd::train::demos_cmd(&a),
        Command::Train(a) => cmd::train::train(&a),
        Command::Recipe { which } => cmd::recipe::recipe_cmd(&which),
        Command::Curves(a) => cmd::train::curves(&a),
        Command::Eval(a) => cmd::train::eval(&a),
        Command::ClosedLoop(a) => cmd::experiments::closed_loop(&a),
        Command::Experiments { which } => cmd::experiments::experiments(&which),
        #[cfg(feature = "serve")]
        Command::Serve(a) => cmd::serve::run(a),
        Command::Bench { which } => cmd::bench::run(which),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
