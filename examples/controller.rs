//! A 10 Hz controller on a long-lived [`Planner`] that plans while it executes.
//!
//! Two threads share a queue of committed actions:
//!
//! * the **executor** keeps a real-time clock: every 100 ms tick it takes the next action from
//!   the queue and sends it to the robot (a tick with an empty queue is a tick with no action
//!   ready, counted), observes the robot, and checks the queue against the observation: the
//!   queued actions are re-simulated from the observed state in the planning model, and when they
//!   no longer reach the goal only the next two are kept (they are still valid moves) and the
//!   planner is asked for a new continuation;
//! * the **planner** plans, from the state the model *predicts* at the end of the queue (not the
//!   state now), a continuation, and appends it, so the next plan is ready before the current
//!   actions run out.
//!
//! ```sh
//! cargo run --release --example controller                 # PushT, fixed goal, instance 0
//! cargo run --release --example controller -- 3 300        # instance 3, at most 300 ticks
//! cargo run --release --example controller -- 3 300 harsh  # in the harsh world
//! ```
//!
//! The robot is PushT's dynamic execution world (`maniskill` by default: Coulomb table
//! friction, ManiSkill's mass and stick, a lagging noisy pusher), not the planner's quasi-static
//! model, as on a real robot. The last line reports the share of ticks with no action ready.

use pachs::domain::execution::ExecutionWorld;
use pachs::domain::pusht::execution::{PushTDynamicWorld, PushTMismatch};
use pachs::domain::pusht::{instance, PushTDomain, PushTState, Variant};
use pachs::domain::Domain;
use pachs::planner::{BudgetSpec, PlanRequest, Planner, PlannerConfig};
use pachs::problem::PushTProblem;
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// What the two threads share.
struct Shared {
    /// The observed state and the committed actions from it.
    observed: PushTState,
    queue: VecDeque<Vec<f32>>,
    /// Whether the queue's actions reach the goal (in the model, from `observed`).
    complete: bool,
    /// Bumped whenever the queue is cut, so a plan made for an older queue is dropped.
    version: u64,
    done: bool,
    plans: usize,
}

/// Keep this many queued actions when the rest stops reaching the goal (the next plan is made
/// from where they end, while they execute).
const KEEP: usize = 2;

/// The actions taken from a plan that did not reach the goal.
const PARTIAL: usize = 5;

/// The queue re-simulated from `s` in the model: the state it ends at, whether every action
/// was accepted, and whether it reached the goal (cut there).
fn predict(
    domain: &PushTDomain,
    s: &PushTState,
    queue: &mut VecDeque<Vec<f32>>,
) -> (PushTState, bool, bool) {
    let mut at = *s;
    for (i, a) in queue.iter().enumerate() {
        if domain.is_goal(&at) {
            queue.truncate(i);
            return (at, true, true);
        }
        let t = domain.evaluate(&at, a);
        if !t.valid {
            queue.truncate(i);
            return (at, false, false);
        }
        at = t.next;
    }
    let goal = domain.is_goal(&at);
    (at, true, goal)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let id: u64 = args.get(1).map_or(Ok(0), |s| s.parse())?;
    let ticks: usize = args.get(2).map_or(Ok(300), |s| s.parse())?;
    let world = args.get(3).map_or("maniskill", String::as_str);
    let mismatch = PushTMismatch::preset(world).ok_or(format!("unknown world `{world}`"))?;
    let period = Duration::from_millis(100);
    // A continuation is planned within 0.25 s, while the queue executes.
    let plan_time = 0.25;

    let planner = Arc::new(Planner::new(PlannerConfig::default())?);
    let cfg = instance(Variant::Fixed, id);
    let domain = Arc::new(PushTDomain::new(cfg.clone())?);
    let mut robot = PushTDynamicWorld::new(mismatch)?;
    let start = robot.reset(&domain, &domain.start());
    let shared = Arc::new((
        Mutex::new(Shared {
            observed: start,
            queue: VecDeque::new(),
            complete: false,
            version: 0,
            done: false,
            plans: 0,
        }),
        Condvar::new(),
    ));

    // The planner thread: plans a continuation from the end of the queue whenever the queue
    // does not reach the goal.
    let plan_thread = {
        let (shared, planner, domain, cfg) =
            (shared.clone(), planner.clone(), domain.clone(), cfg.clone());
        std::thread::spawn(move || -> Result<(), String> {
            let (lock, cv) = &*shared;
            loop {
                let (from, version) = {
                    let mut sh = lock.lock().unwrap();
                    while !sh.done && sh.complete {
                        sh = cv.wait(sh).unwrap();
                    }
                    if sh.done {
                        return Ok(());
                    }
                    let observed = sh.observed;
                    let (end, _, _) = predict(&domain, &observed, &mut sh.queue);
                    (end, sh.version)
                };
                let mut req = PlanRequest::new(PushTProblem::config(cfg.clone()));
                req.start = Some(domain.state_to_vec(&from));
                req.params = Some(serde_json::json!({"threads": 2}));
                req.budget = BudgetSpec {
                    time_limit_s: Some(plan_time),
                    ..BudgetSpec::default()
                };
                let report = planner.plan(&req, None).map_err(|e| e.to_string())?;
                let actions: Vec<Vec<f32>> =
                    serde_json::from_value(report["plan"]["actions"].clone())
                        .map_err(|e| e.to_string())?;
                let solved = report["solved"].as_bool().unwrap_or(false);
                let mut sh = lock.lock().unwrap();
                sh.plans += 1;
                if sh.version == version && !actions.is_empty() {
                    // A partial plan contributes its first few actions only (enough to keep the
                    // executor busy while the next continuation is planned).
                    let n = if solved {
                        actions.len()
                    } else {
                        actions.len().min(PARTIAL)
                    };
                    sh.queue.extend(actions.into_iter().take(n));
                    sh.complete = solved;
                }
                cv.notify_all();
            }
        })
    };

    // The first plan before the clock starts (the robot is at rest).
    {
        let (lock, cv) = &*shared;
        let mut sh = lock.lock().unwrap();
        while sh.queue.is_empty() && sh.plans < 3 {
            sh = cv.wait(sh).unwrap();
        }
    }
    let (lock, cv) = &*shared;
    let (mut empty_ticks, mut executed, mut cuts) = (0usize, 0usize, 0usize);
    let mut reached = None;
    let clock = Instant::now();
    for tick in 0..ticks {
        let next_tick = clock + period * (tick as u32 + 1);
        let action = lock.lock().unwrap().queue.pop_front();
        match action {
            None => empty_ticks += 1,
            Some(a) => {
                let (s, _) = robot.execute(&domain, &a)?;
                executed += 1;
                let mut sh = lock.lock().unwrap();
                sh.observed = s;
                if domain.is_goal(&s) {
                    reached = Some(tick + 1);
                    break;
                }
                // Does the rest of the queue still reach the goal from here?
                let mut q = std::mem::take(&mut sh.queue);
                let before = q.len();
                let (_, valid, goal) = predict(&domain, &s, &mut q);
                if !(valid && goal) {
                    q.truncate(KEEP);
                    sh.complete = false;
                }
                if q.len() != before {
                    // Cut: a continuation planned for the old queue's end no longer fits.
                    cuts += 1;
                    sh.version += 1;
                }
                sh.queue = q;
                cv.notify_all();
            }
        }
        if tick % 20 == 0 {
            let sh = lock.lock().unwrap();
            println!(
                "tick {tick:3}: overlap {:.3}, {} actions queued, {} plans",
                domain.overlap(&sh.observed),
                sh.queue.len(),
                sh.plans
            );
        }
        std::thread::sleep(next_tick.saturating_duration_since(Instant::now()));
    }
    let plans = {
        let mut sh = lock.lock().unwrap();
        sh.done = true;
        cv.notify_all();
        sh.plans
    };
    plan_thread
        .join()
        .map_err(|_| "the planner thread panicked")??;
    let total = reached.unwrap_or(ticks);
    match reached {
        Some(t) => println!("goal reached after {t} ticks ({executed} actions executed)"),
        None => println!("stopped after {ticks} ticks without the goal"),
    }
    println!(
        "{} of {total} ticks had no action ready ({:.1}%); {plans} plans, {cuts} queues cut",
        empty_ticks,
        100.0 * empty_ticks as f64 / total.max(1) as f64
    );
    Ok(())
}
