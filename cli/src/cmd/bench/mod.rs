//! `pachs bench`: benchmarks that print JSON. The subcommand enum and its dispatch are here;
//! each bench lives in its own file with its flags (`serve`, `overshoot` and `stress` in
//! `cli::reliability`), and `shared` holds what several use (tallies, timing, JSON output).

mod asynchronous;
mod inference;
mod panda;
mod pusht;
mod shared;
mod threads;
mod train;
mod trained;

pub use asynchronous::AsyncBench;
pub use inference::InferenceArgs;
pub use panda::PandaArgs;
pub use pusht::PushtArgs;
pub use threads::ThreadsArgs;
pub use train::TrainArgs;
pub use trained::TrainedArgs;

use clap::Subcommand;

#[derive(Subcommand)]
/// `pachs bench` subcommands.
pub enum BenchCommand {
    /// Load test of `pachs serve`: a server on loopback, N requests from M client threads
    /// over HTTP; latency percentiles, status counts, the shared dispatchers' batches.
    #[cfg(feature = "serve")]
    Serve(crate::cmd::reliability::LoadArgs),
    /// Wall-clock limits: how far past its limit each search returns, per domain.
    Overshoot(crate::cmd::reliability::OvershootArgs),
    /// Many threads on one planner with a watchdog: no deadlock, every solved plan replays,
    /// every answer compared with a lone run of its request.
    Stress(crate::cmd::reliability::StressArgs),
    /// A trained model on a domain's test instances: its single rollout, parallel rollouts,
    /// beam search, PACHS with its critic, PACHS with the critic off (w = 0), and ePA*SE for
    /// reference, every one to the same edge budget.
    Trained(TrainedArgs),
    /// SAC updates per second on the CPU backend (the shipped runs' shapes: Panda observation
    /// and action sizes, 256-256 networks, batch 256).
    Train(TrainArgs),
    /// Actor + twin-critic forward throughput ((state, action) pairs per second) by batch size,
    /// and the dispatcher's overhead against calling the networks directly.
    Inference(InferenceArgs),
    /// Microseconds per PushT edge evaluation (one action, 10 physics substeps), and optionally
    /// success of the algorithms on the fixed test sets.
    Pusht(PushtArgs),
    /// Microseconds per configuration check and per edge check of the Panda (FK + all spheres
    /// against the shelf), on random configurations.
    Panda(PandaArgs),
    /// Asynchronous vs blocking expansions: PACHS's edges/s, mean dispatcher batch, planning
    /// time and success by threads, in-flight bound and an added proposer latency (a stand-in
    /// for a GPU round trip), on the shipped models' test sets or the toy domain.
    Async(AsyncBench),
    /// Edges evaluated per second at 1, 2, 4 threads (1 ms of CPU work per edge), and edges
    /// per expansion of PACHS vs ePA*SE.
    Threads(ThreadsArgs),
}

/// Runs `pachs bench`.
pub fn run(which: BenchCommand) -> Result<(), String> {
    match which {
        #[cfg(feature = "serve")]
        BenchCommand::Serve(a) => crate::cmd::reliability::bench_serve(&a),
        BenchCommand::Overshoot(a) => crate::cmd::reliability::bench_overshoot(&a),
        BenchCommand::Stress(a) => crate::cmd::reliability::bench_stress(&a),
        BenchCommand::Trained(a) => trained::bench_trained(&a),
        BenchCommand::Train(a) => train::bench_train(&a),
        BenchCommand::Inference(a) => inference::bench_inference(&a),
        BenchCommand::Pusht(a) => pusht::bench_pusht(&a),
        BenchCommand::Panda(a) => panda::bench_panda(&a),
        BenchCommand::Async(a) => asynchronous::bench_async(&a),
        BenchCommand::Threads(a) => threads::bench_threads(&a),
    }
}
