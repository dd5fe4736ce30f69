//! The `pachs` command line: demo, plan, bench.

use clap::{Args, Parser, Subcommand};
use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
use pachs::domain::SyntheticWork;
use pachs::experiments::{self, threads, AlgoParams, Algorithm};
use pachs::policy::Locked;
use pachs::search::{Budget, Cancel};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "pachs", version, about = "Parallel Actor-Critic Heuristic Search: make trained robot policies plan")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plan one instance of every domain with the best proposer available and say what happened.
    Demo,
    /// Plan one instance with one algorithm.
    Plan(PlanArgs),
    /// Draw plans as SVG: PACHS, ePA*SE and the single rollout on one toy instance.
    Render {
        /// Toy instance (as for `plan`).
        #[arg(long, default_value = "wall")]
        instance: String,
        /// Critic of the toy proposer: euclidean or field.
        #[arg(long, default_value = "euclidean")]
        critic: String,
        /// Output file.
        #[arg(long, default_value = "plan.svg")]
        out: std::path::PathBuf,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Benchmarks that print JSON.
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Edges evaluated per second at 1, 2, 4 threads (1 ms of CPU work per edge), and edges
    /// per expansion of PACHS vs ePA*SE.
    Threads {
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Thread counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        threads: Vec<usize>,
        /// CPU work per edge, milliseconds.
        #[arg(long, default_value_t = 1.0)]
        work_ms: f64,
        /// Edge budget per throughput run.
        #[arg(long, default_value_t = 400)]
        edges: u64,
        /// Runs per thread count (best kept).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Toy instances for the edges-per-expansion comparison.
        #[arg(long, default_value_t = 20)]
        instances: u64,
    },
}

#[derive(Args)]
struct PlanArgs {
    /// Domain (only `toy` so far).
    #[arg(long, default_value = "toy")]
    domain: String,
    /// Algorithm: pachs, epase, single-rollout, parallel-rollout, beam.
    #[arg(long, default_value = "pachs")]
    algo: Algorithm,
    /// Toy instance: open-field, wall, u-trap, enclosed, easy:SEED, cluttered:SEED, trap:SEED.
    #[arg(long, default_value = "wall")]
    instance: String,
    /// A toy configuration as JSON (overrides --instance).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Critic of the toy proposer: `euclidean` (obstacle-blind) or `field` (obstacle-aware
    /// distance field, a stand-in for a trained critic).
    #[arg(long, default_value = "euclidean")]
    critic: String,
    /// Extra CPU work per evaluated edge, milliseconds (stands in for physics).
    #[arg(long, default_value_t = 0.0)]
    work_ms: f64,
    /// Worker threads.
    #[arg(long, default_value_t = AlgoParams::default().threads)]
    threads: usize,
    /// Actions per expansion (PACHS) or samples per beam state (beam).
    #[arg(long, default_value_t = AlgoParams::default().k)]
    k: usize,
    /// Heuristic weight w.
    #[arg(long, allow_hyphen_values = true, default_value_t = AlgoParams::default().w)]
    w: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Do not force the mean action among the K.
    #[arg(long)]
    no_mean: bool,
    /// Beam width.
    #[arg(long, default_value_t = AlgoParams::default().beam_width)]
    beam_width: usize,
    /// Horizon of rollouts and beam layers.
    #[arg(long, default_value_t = AlgoParams::default().horizon)]
    horizon: usize,
    /// Most rollouts of parallel-rollout (0: until the budget ends).
    #[arg(long, default_value_t = 64)]
    max_rollouts: u64,
    /// Most edges evaluated.
    #[arg(long)]
    budget_edges: Option<u64>,
    /// Most expansions.
    #[arg(long)]
    budget_expansions: Option<u64>,
    /// Wall-time limit, seconds.
    #[arg(long, allow_hyphen_values = true)]
    time_limit: Option<f64>,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    json: bool,
}

fn toy_instance(name: &str) -> Result<ToyConfig, String> {
    let seeded = |prefix: &str| name.strip_prefix(prefix).map(|s| s.parse::<u64>().map_err(|e| format!("bad seed in `{name}`: {e}")));
    Ok(match name {
        "open-field" => ToyConfig::open_field(),
        "wall" => ToyConfig::wall_with_gap(),
        "u-trap" => ToyConfig::u_trap(),
        "enclosed" => ToyConfig::enclosed_goal(),
        _ if name.starts_with("trap:") => ToyConfig::trap(seeded("trap:").expect("prefix checked")?),
        _ => {
            if let Some(s) = seeded("easy:") {
                ToyConfig::easy(s?)
            } else if let Some(s) = seeded("cluttered:") {
                ToyConfig::cluttered(s?, 14)
            } else {
                return Err(format!("unknown toy instance `{name}` (open-field, wall, u-trap, enclosed, easy:SEED, cluttered:SEED, trap:SEED)"));
            }
        }
    })
}

fn plan(args: PlanArgs) -> Result<(), String> {
    if args.domain != "toy" {
        return Err(format!("unknown domain `{}` (available: toy)", args.domain));
    }
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            serde_json::from_str(&text).map_err(|e| format!("malformed toy config {}: {e}", path.display()))?
        }
        None => toy_instance(&args.instance)?,
    };
    if !(args.work_ms.is_finite() && args.work_ms >= 0.0) {
        return Err(format!("--work-ms must be finite and non-negative, got {}", args.work_ms));
    }
    if args.work_ms > 0.0 {
        cfg.work = SyntheticWork::calibrate(Duration::from_secs_f64(args.work_ms / 1e3));
    }
    let domain = ToyDomain::new(cfg).map_err(|e| e.to_string())?;
    let proposer = Locked::new(toy_proposer(&domain, &args.critic)?);
    let mut budget = Budget { max_edges: args.budget_edges, max_expansions: args.budget_expansions, ..Budget::default() };
    if let Some(t) = args.time_limit {
        if !(t.is_finite() && t >= 0.0) {
            return Err(format!("--time-limit must be finite and non-negative, got {t}"));
        }
        budget.time_limit = Some(Duration::from_secs_f64(t));
    }
    budget.cancel = Some(Cancel::new());
    let params = AlgoParams {
        threads: args.threads,
        k: args.k,
        w: args.w,
        seed: args.seed,
        include_mean: !args.no_mean,
        beam_width: args.beam_width,
        horizon: args.horizon,
        max_rollouts: (args.max_rollouts > 0).then_some(args.max_rollouts),
    };
    let report = experiments::run_algorithm(args.algo, &params, &domain, &proposer, &budget).map_err(|e| e.to_string())?;
    if args.json {
        println!("{}", serde_json::to_string(&experiments::report_json(&domain, &report)).map_err(|e| e.to_string())?);
    } else {
        println!("{}", experiments::report_summary(&domain, &report));
    }
    Ok(())
}

fn toy_proposer(domain: &ToyDomain, critic: &str) -> Result<ToyProposer, String> {
    match critic {
        "euclidean" => Ok(ToyProposer::for_domain(domain)),
        "field" => Ok(ToyProposer::with_distance_field(domain, 0.1)),
        other => Err(format!("unknown critic `{other}` (euclidean, field)")),
    }
}

fn render(instance: &str, critic: &str, out: &std::path::Path, seed: u64) -> Result<(), String> {
    let domain = ToyDomain::new(toy_instance(instance)?).map_err(|e| e.to_string())?;
    let proposer = Locked::new(toy_proposer(&domain, critic)?);
    let params = AlgoParams { threads: 1, seed, ..AlgoParams::default() };
    let colors = ["#d1495b", "#edae49", "#00798c"];
    let mut reports = Vec::new();
    for algo in [Algorithm::Pachs, Algorithm::Epase, Algorithm::SingleRollout] {
        let r = experiments::run_algorithm(algo, &params, &domain, &proposer, &Budget::edges(100_000)).map_err(|e| e.to_string())?;
        println!("{}", experiments::report_summary(&domain, &r));
        reports.push(r);
    }
    let traces: Vec<_> = reports
        .iter()
        .zip(colors)
        .map(|(r, color)| experiments::svg::Trace {
            label: format!("{}: {}, cost {:.2}, {} edges evaluated", r.stats.algorithm, r.outcome.status().as_str(), r.outcome.plan().cost(), r.stats.edges_evaluated),
            color,
            plan: r.outcome.plan(),
        })
        .collect();
    std::fs::write(out, experiments::svg::toy_svg(&domain, &traces, 48.0)).map_err(|e| format!("cannot write {}: {e}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

fn demo() -> Result<(), String> {
    println!("pachs demo: every domain, best proposer available.");
    println!("toy domain (point mass among discs), instance `wall` (a wall with a gap; the straight line is blocked).");
    println!("proposer: the toy domain's hand-made proposer (no trained weights exist for this domain).");
    let domain = ToyDomain::new(ToyConfig::wall_with_gap()).map_err(|e| e.to_string())?;
    let proposer = Locked::new(ToyProposer::for_domain(&domain));
    let params = AlgoParams { threads: 2, ..AlgoParams::default() };
    for algo in [Algorithm::SingleRollout, Algorithm::Pachs, Algorithm::Epase] {
        let report = experiments::run_algorithm(algo, &params, &domain, &proposer, &Budget::edges(20_000).with_time_limit(Duration::from_secs(30)))
            .map_err(|e| e.to_string())?;
        println!("  {}", experiments::report_summary(&domain, &report));
    }
    println!("(solved plans were re-checked by replaying every edge through the domain)");
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo => demo(),
        Command::Plan(args) => plan(args),
        Command::Render { instance, critic, out, seed } => render(&instance, &critic, &out, seed),
        Command::Bench { which: BenchCommand::Threads { json, threads, work_ms, edges, repeats, instances } } => {
            let cfg = threads::ThreadsBenchConfig { threads, work_ms, edges, repeats, instances };
            let steps = (cfg.threads.len() * cfg.repeats.max(1) + 2 * (Algorithm::ALL.len() + 1)) as u64;
            let bar = indicatif::ProgressBar::new(steps);
            bar.set_style(indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}").expect("valid template"));
            let report = threads::run(&cfg, |msg| {
                bar.inc(1);
                bar.set_message(msg.to_string());
            });
            bar.finish_and_clear();
            if json {
                println!("{}", serde_json::to_string_pretty(&report).expect("report serialises"));
            } else {
                for p in &report.pachs {
                    println!("{} threads: {:.0} edges/s, parallel efficiency {:.3}", p.threads, p.edges_per_s, p.parallel_efficiency);
                }
                for c in &report.comparison {
                    println!("{} on {}: solved {}/{}, {:.2} edges/expansion, {:.0} edges/instance", c.algorithm, c.instance_set, c.solved, c.instances, c.edges_per_expansion, c.mean_edges_evaluated);
                }
            }
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
