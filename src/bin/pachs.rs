//! The `pachs` command line: parses the arguments and hands each subcommand to its module in
//! [`pachs::cli`].

/// mimalloc keeps freed memory for reuse; glibc's malloc hands large blocks (the networks'
/// activations, megabytes at a few hundred states) back to the OS, and the next forward then
/// page-faults them in again: under glibc, a 16384x256x256 matmul on flex took twice as long
/// (`cargo run --release --example matmul_probe`). A library cannot pick the allocator, so
/// embedders should do the same (docs/networks.md, "CPU speed").
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Parser, Subcommand};
use pachs::cli;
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
    Plan(cli::plan::PlanArgs),
    /// The Panda arm: forward kinematics and collision checks.
    Panda {
        #[command(subcommand)]
        which: cli::domains::PandaCommand,
    },
    /// PushT geometry.
    Pusht {
        #[command(subcommand)]
        which: cli::domains::PushtCommand,
    },
    /// Draw plans as SVG. toy: PACHS, ePA*SE and the single rollout on one instance; panda-shelf:
    /// three orthographic views of a PACHS plan.
    Render(cli::domains::RenderArgs),
    /// Print a model's mean action, log-std, and Q1/Q2 for an observation (and an action).
    Inspect(cli::inspect::InspectArgs),
    /// Collect demonstrations: PACHS on training instances (never test ids) with the hand-made
    /// proposer or a trained model; every solved plan, replayed, into a `pachs-demos` file that
    /// `pachs train` takes (config field `demos`).
    Demos(cli::train::DemosArgs),
    /// Train a SAC model (Burn, autodiff) on a domain; writes model.safetensors + card, log.csv,
    /// curves.svg and a resumable checkpoint under --out.
    Train(cli::train::TrainArgs),
    /// Rebuild a shipped model from the repository alone: check a recipe (recipes/*.json: every
    /// input tracked in git or made by an earlier step), run it, or edit a model card.
    Recipe {
        #[command(subcommand)]
        which: cli::recipe::RecipeCommand,
    },
    /// Redraw a training log's curves (return and success against steps) as SVG.
    Curves(cli::train::CurvesArgs),
    /// Evaluate a model: the actor's single rollout (mean action) on the fixed test instances,
    /// and the critic's Spearman correlation with realised costs.
    Eval(cli::train::EvalArgs),
    /// Closed loop: plan under a wall-clock budget, execute the first actions in an execution
    /// world that is not the planning model, observe, replan; until success or a limit.
    ClosedLoop(cli::experiments::ClosedLoopArgs),
    /// The paper's experiments: run a suite (sharded, resumable), merge shards, report.
    Experiments {
        #[command(subcommand)]
        which: cli::experiments::ExperimentsCommand,
    },
    /// The HTTP planning service on one long-lived planner: POST /v1/plan, DELETE
    /// /v1/plan/{id}, GET /healthz, GET /metrics (Prometheus); stops on SIGTERM.
    #[cfg(feature = "serve")]
    Serve(cli::serve::ServeArgs),
    /// Benchmarks that print JSON.
    Bench {
        #[command(subcommand)]
        which: cli::bench::BenchCommand,
    },
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Demo => cli::plan::demo(),
        Command::Plan(a) => cli::plan::plan(a),
        Command::Panda { which } => cli::domains::panda_cmd(which),
        Command::Pusht { which } => cli::domains::pusht_cmd(which),
        Command::Render(a) => cli::domains::render_cmd(&a),
        Command::Inspect(a) => cli::inspect::run(&a),
        Command::Demos(a) => cli::train::demos_cmd(&a),
        Command::Train(a) => cli::train::train(&a),
        Command::Recipe { which } => cli::recipe::recipe_cmd(&which),
        Command::Curves(a) => cli::train::curves(&a),
        Command::Eval(a) => cli::train::eval(&a),
        Command::ClosedLoop(a) => cli::experiments::closed_loop(&a),
        Command::Experiments { which } => cli::experiments::experiments(&which),
        #[cfg(feature = "serve")]
        Command::Serve(a) => cli::serve::run(a),
        Command::Bench { which } => cli::bench::run(which),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
