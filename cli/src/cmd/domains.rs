//! `pachs panda`, `pachs pusht` (kinematics, collision checks, geometry, test sets) and
//! `pachs render` (plans as SVG).

use super::plan::panda_domain;
use super::plan::panda_proposer;
use super::plan::toy_instance;
use super::plan::toy_proposer;
use clap::Args;
use clap::Subcommand;
use pachs::domain::panda::collision::CollisionChecker;
use pachs::domain::panda::kinematics::forward;
use pachs::domain::panda::kinematics::pose_parts;
use pachs::domain::panda::scene::Scene;
use pachs::domain::panda::shelf;
use pachs::domain::panda::shelf::ShelfConfig;
use pachs::domain::pusht;
use pachs::domain::pusht::geometry::overlap;
use pachs::domain::pusht::geometry::Pose2;
use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::PushTDomain;
use pachs::domain::pusht::Variant;
use pachs::domain::toy::ToyDomain;
use pachs::domain::DomainKind;
use pachs::policy::weights::SearchDefaults;
use pachs::policy::Locked;
use pachs::policy::ProposerHandle;
use pachs::search::AlgoParams;
use pachs::search::Algorithm;
use pachs::search::Budget;
use pachs::search::SearchReport;
use serde_json::json;

#[derive(Subcommand)]
/// `pachs pusht` subcommands.
pub enum PushtCommand {
    /// The fixed test set of a variant (every experiment uses the first 100), as JSON.
    Instances {
        /// fixed, random or obstacles.
        #[arg(long, default_value = "fixed")]
        variant: Variant,
        /// How many.
        #[arg(long, default_value_t = 100)]
        n: u64,
        /// Print the one fresh instance this seed draws (what `plan --instance-seed` plans on,
        /// never a test-set instance) instead of the test set.
        #[arg(long, conflicts_with = "n")]
        instance_seed: Option<u64>,
    },
    /// The overlap of the block's T at a pose with the goal's T.
    Overlap {
        /// Block pose x,y,yaw (metres, radians).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        pose: Vec<f64>,
        /// Goal pose x,y,yaw (default: the fixed goal).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        goal: Option<Vec<f64>>,
        /// How the overlap is measured: exact (polygon clipping) or maniskill (ManiSkill
        /// PushT-v1's 64 x 64 raster, its success test).
        #[arg(long, default_value = "exact")]
        rule: pusht::SuccessRule,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
/// `pachs panda` subcommands.
pub enum PandaCommand {
    /// The fixed test set of the shelf task (every experiment uses the first 100), as JSON.
    Instances {
        /// How many.
        #[arg(long, default_value_t = 100)]
        n: u64,
    },
    /// Every link frame's pose, the flange pose and the TCP position for a configuration.
    Fk {
        /// Joint angles q1,...,q7 (radians).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f64>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Whether a configuration is valid in a scene: the first contact and the clearance.
    Check {
        /// Scene JSON (default: the shelf task's scene).
        #[arg(long)]
        scene: Option<std::path::PathBuf>,
        /// Joint angles q1,...,q7 (radians).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f64>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn pose3(v: &[f64], what: &str) -> Result<Pose2, String> {
    match v {
        [x, y, yaw] if v.iter().all(|a| a.is_finite()) => Ok(Pose2::new(*x, *y, *yaw)),
        _ => Err(format!("{what} takes 3 finite values x,y,yaw, got {v:?}")),
    }
}

/// Runs `pachs pusht`.
pub fn pusht_cmd(which: PushtCommand) -> Result<(), String> {
    match which {
        PushtCommand::Instances {
            variant,
            n,
            instance_seed,
        } => {
            let instances = match instance_seed {
                Some(seed) => {
                    let id = pachs::planner::FRESH_PUSHT
                        .checked_add(seed)
                        .ok_or_else(|| {
                            format!("--instance-seed must be below 2^64 - 2^40, got {seed}")
                        })?;
                    vec![pusht::instance(variant, id)]
                }
                None => pusht::test_set(variant, n),
            };
            println!(
                "{}",
                serde_json::to_string_pretty(&json!({"variant": variant, "instances": instances}))
                    .map_err(|e| e.to_string())?
            );
            Ok(())
        }
        PushtCommand::Overlap {
            pose,
            goal,
            rule,
            json,
        } => {
            let p = pose3(&pose, "--pose")?;
            let g = match goal {
                Some(g) => pose3(&g, "--goal")?,
                None => pusht::FIXED_GOAL,
            };
            let o = match rule {
                pusht::SuccessRule::Exact => overlap(&p, &g),
                pusht::SuccessRule::Maniskill => pusht::geometry::maniskill_intersection(&p, &g),
            };
            if json {
                println!(
                    "{}",
                    json!({"pose": [p.x, p.y, p.yaw], "goal": [g.x, g.y, g.yaw], "rule": rule, "overlap": o, "success": o >= 0.9})
                );
            } else {
                println!("overlap {o:.6}");
            }
            Ok(())
        }
    }
}

pub(crate) fn q7(q: &[f64]) -> Result<[f64; 7], String> {
    q.try_into()
        .map_err(|_| format!("--q takes 7 joint angles, got {}", q.len()))
}

/// Runs `pachs panda`.
pub fn panda_cmd(which: PandaCommand) -> Result<(), String> {
    match which {
        PandaCommand::Instances { n } => {
            let cfg = ShelfConfig::default();
            println!(
                "{}",
                serde_json::to_string_pretty(
                    &json!({"shelf": cfg, "instances": shelf::test_set(&cfg, n)})
                )
                .map_err(|e| e.to_string())?
            );
            Ok(())
        }
        PandaCommand::Fk { q, json } => {
            let q = q7(&q)?;
            if !q.iter().all(|v| v.is_finite()) {
                return Err("--q must be finite".into());
            }
            let f = forward(&q);
            let pose = |t: &glam::DAffine3| {
                let (p, r) = pose_parts(t);
                json!({"position": p, "quaternion_xyzw": r})
            };
            let links: Vec<_> = f
                .links
                .iter()
                .enumerate()
                .map(|(i, t)| json!({"frame": format!("panda_link{i}"), "pose": pose(t)}))
                .collect();
            let out = json!({"q": q, "links": links, "flange": pose(&f.flange), "hand": pose(&f.hand), "tcp": f.tcp.translation.to_array()});
            if json {
                println!("{out}");
            } else {
                let t = f.tcp.translation;
                println!(
                    "flange {:.4?}, TCP ({:.4}, {:.4}, {:.4})",
                    f.flange.translation.to_array(),
                    t.x,
                    t.y,
                    t.z
                );
            }
            Ok(())
        }
        PandaCommand::Check { scene, q, json } => {
            let q = q7(&q)?;
            let scene = match scene {
                Some(p) => Scene::from_file(&p).map_err(|e| e.to_string())?,
                None => ShelfConfig::default().scene(),
            };
            let c = CollisionChecker::new(&scene).check(&q);
            if json {
                println!("{}", serde_json::to_string(&c).map_err(|e| e.to_string())?);
            } else {
                println!(
                    "valid: {}, contact: {:?}, min clearance {:.4} m",
                    c.valid, c.contact, c.min_clearance
                );
            }
            Ok(())
        }
    }
}

/// PACHS for `render` on a model domain: with the trained model of `--weights` (its
/// ensemble, at its card's search settings) when one is loaded, else with the hand-made
/// proposer `hand` makes; prints the one-line summary.
fn render_pachs<D: pachs::domain::Domain>(
    domain: &D,
    network: Option<&(pachs::policy::dispatch::Dispatcher, SearchDefaults)>,
    hand: impl FnOnce() -> Result<Box<dyn ProposerHandle>, String>,
    seed: u64,
    budget: u64,
) -> Result<SearchReport<D::State>, String> {
    let base = AlgoParams {
        threads: 2,
        seed,
        w: pachs::policy::weights::MODEL_W,
        horizon: pachs::domain::default_horizon(domain.name()),
        ..AlgoParams::default()
    };
    let own;
    let (proposer, params): (&dyn ProposerHandle, AlgoParams) = match network {
        Some((d, card)) => (d, base.with_card(card)),
        None => {
            own = hand()?;
            (own.as_ref(), base)
        }
    };
    let r = pachs::search::run_algorithm(
        Algorithm::Pachs,
        &params,
        domain,
        proposer,
        &Budget::edges(budget),
    )
    .map_err(|e| e.to_string())?;
    println!("{}", pachs::search::report_summary(domain, &r));
    Ok(r)
}

/// The trained model of `--weights` with its card's search settings, if one is given.
type RenderNetwork = Option<(pachs::policy::dispatch::Dispatcher, SearchDefaults)>;

/// `pachs render`: checks the flags, plans and writes the domain's picture to `--out`.
pub(crate) fn render(a: &RenderArgs) -> Result<(), String> {
    let kind: DomainKind = a.domain.parse()?;
    let budget = render_budget(a, kind)?;
    let (network, who) = render_network(a)?;
    let svg = match kind {
        DomainKind::Toy => render_toy(a)?,
        DomainKind::PandaShelf => render_panda(a, network.as_ref(), &who, budget)?,
        DomainKind::Pusht => render_pusht(a, network.as_ref(), &who, budget)?,
    };
    std::fs::write(&a.out, svg).map_err(|e| format!("cannot write {}: {e}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Checks that `render`'s flags fit the domain `kind` and one another; the edge budget of
/// the panda-shelf and pusht searches (default 100000).
fn render_budget(a: &RenderArgs, kind: DomainKind) -> Result<u64, String> {
    let budget = match (a.budget, kind) {
        (Some(_), DomainKind::Toy) => {
            return Err("--budget applies to panda-shelf and pusht (the toy picture runs three algorithms at 100k edges)".into())
        }
        (Some(0), _) => return Err("--budget must be positive".into()),
        (b, _) => b.unwrap_or(100_000),
    };
    if a.critic.is_some() && kind == DomainKind::Pusht {
        return Err(
            "--critic applies to toy and panda-shelf (PushT's hand-made proposer has one critic)"
                .into(),
        );
    }
    if a.variant.is_some() && kind != DomainKind::Pusht {
        return Err("--variant applies to pusht only".into());
    }
    if a.weights.is_some() && kind == DomainKind::Toy {
        return Err(
            "--weights applies to panda-shelf and pusht (the toy has no trained model)".into(),
        );
    }
    if a.weights.is_some() && a.critic.is_some() {
        return Err("--critic is the hand-made proposer's: give it without --weights".into());
    }
    Ok(budget)
}

/// The trained model of --weights (with its ensemble) and its card's search settings, and
/// who proposed, for the picture's title.
fn render_network(a: &RenderArgs) -> Result<(RenderNetwork, String), String> {
    let domain = a.domain.as_str();
    Ok(match &a.weights {
        Some(path) => {
            pachs::models::check_model_for(path, domain)?;
            let card = pachs::models::card_search(Some(path));
            let dispatcher = super::plan::network_dispatcher(path, card.std_scale)?;
            let members = pachs::models::ensemble_members(path)?.len();
            let file = path.file_name().map_or_else(
                || path.display().to_string(),
                |f| f.to_string_lossy().into(),
            );
            let who = match members {
                0 => file,
                n => format!("{file} + {n} ensemble members"),
            };
            (Some((dispatcher, card)), who)
        }
        None => (None, "hand-made proposer".to_string()),
    })
}

/// The toy picture: PACHS, E-PASE and single rollout at 100k edges on one instance with the
/// hand-made proposer, each plan traced in its colour.
fn render_toy(a: &RenderArgs) -> Result<String, String> {
    let domain = ToyDomain::new(toy_instance(a.instance.as_deref().unwrap_or("wall"))?)
        .map_err(|e| e.to_string())?;
    let critic = a.critic.as_deref().unwrap_or("euclidean");
    let proposer = Locked::new(toy_proposer(&domain, critic)?);
    let params = AlgoParams {
        threads: 1,
        seed: a.seed,
        ..AlgoParams::default()
    };
    let colors = ["#d1495b", "#edae49", "#00798c"];
    let mut reports = Vec::new();
    for algo in [Algorithm::Pachs, Algorithm::Epase, Algorithm::SingleRollout] {
        let r = pachs::search::run_algorithm(
            algo,
            &params,
            &domain,
            &proposer,
            &Budget::edges(100_000),
        )
        .map_err(|e| e.to_string())?;
        println!("{}", pachs::search::report_summary(&domain, &r));
        reports.push(r);
    }
    let traces: Vec<_> = reports
        .iter()
        .zip(colors)
        .map(|(r, color)| pachs::render::Trace {
            label: format!(
                "{}: {}, cost {:.2}, {} edges evaluated",
                r.stats.algorithm,
                r.outcome.status().as_str(),
                r.outcome.plan().cost(),
                r.stats.edges_evaluated
            ),
            color,
            plan: r.outcome.plan(),
        })
        .collect();
    Ok(pachs::render::toy_svg(&domain, &traces, 48.0))
}

/// The panda-shelf picture: one PACHS plan (by `network` or the hand-made proposer) in
/// three views.
fn render_panda(
    a: &RenderArgs,
    network: Option<&(pachs::policy::dispatch::Dispatcher, SearchDefaults)>,
    who: &str,
    budget: u64,
) -> Result<String, String> {
    let domain = panda_domain(a.instance.as_deref())?;
    let critic = a.critic.as_deref().unwrap_or("field");
    let hand = || -> Result<Box<dyn ProposerHandle>, String> {
        Ok(Box::new(Locked::new(panda_proposer(&domain, critic)?)))
    };
    let r = render_pachs(&domain, network, hand, a.seed, budget)?;
    let title = format!(
        "PACHS ({}) on panda-shelf instance {}: {}, cost {:.2} rad, {} edges evaluated",
        who,
        a.instance.as_deref().unwrap_or("0"),
        r.outcome.status().as_str(),
        r.outcome.plan().cost(),
        r.stats.edges_evaluated
    );
    Ok(pachs::render::panda_svg(&domain, r.outcome.plan(), &title))
}

/// The pusht picture: one PACHS plan (by `network` or the hand-made proposer) on a test-set
/// instance of `--variant`, from above.
fn render_pusht(
    a: &RenderArgs,
    network: Option<&(pachs::policy::dispatch::Dispatcher, SearchDefaults)>,
    who: &str,
    budget: u64,
) -> Result<String, String> {
    let id: u64 = a
        .instance
        .as_deref()
        .unwrap_or("0")
        .parse()
        .map_err(|e| format!("--instance for pusht is a test-set index: {e}"))?;
    let variant: Variant = a.variant.as_deref().unwrap_or("fixed").parse()?;
    let domain = PushTDomain::new(pusht::instance(variant, id)).map_err(|e| e.to_string())?;
    let hand = || -> Result<Box<dyn ProposerHandle>, String> {
        Ok(Box::new(Locked::new(PushTHandProposer::new(
            domain.config(),
        ))))
    };
    let r = render_pachs(&domain, network, hand, a.seed, budget)?;
    let title = format!(
        "PACHS ({}), PushT {} #{id}: {}, {} steps, overlap {:.2}, {} edges",
        who,
        match variant {
            Variant::Fixed => "fixed goal",
            Variant::Random => "random goal",
            Variant::Obstacles => "obstacles",
        },
        r.outcome.status().as_str(),
        r.outcome.plan().steps(),
        domain.overlap(r.outcome.plan().last()),
        r.stats.edges_evaluated
    );
    Ok(pachs::render::pusht_svg(&domain, r.outcome.plan(), &title))
}

/// Flags of `pachs render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Domain: toy, panda-shelf or pusht.
    #[arg(long, default_value = "toy")]
    pub domain: String,
    /// Instance (as for `plan`; for pusht a test-set index of --variant).
    #[arg(long)]
    pub instance: Option<String>,
    /// PushT variant: fixed (default), random or obstacles.
    #[arg(long)]
    pub variant: Option<String>,
    /// A trained model (panda-shelf, pusht) that proposes and scores instead of the hand-made
    /// proposer, at its card's search settings (with the ensemble the card lists).
    #[arg(long)]
    pub weights: Option<std::path::PathBuf>,
    /// Critic of the hand proposer: euclidean or field.
    #[arg(long)]
    pub critic: Option<String>,
    /// Edge budget of the panda-shelf and pusht searches (default 100000).
    #[arg(long)]
    pub budget: Option<u64>,
    /// Output file.
    #[arg(long, default_value = "plan.svg")]
    pub out: std::path::PathBuf,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Runs `pachs render`.
pub fn render_cmd(a: &RenderArgs) -> Result<(), String> {
    render(a)
}
