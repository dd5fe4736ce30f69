//! A 10 Hz control loop on a long-lived [`Planner`]: every tick it observes the (simulated)
//! robot, plans from the observed state with a deadline that leaves time to act, and sends the
//! first action of the plan; it stops at the goal or after a number of ticks.
//!
//! ```sh
//! cargo run --release --example controller            # PushT, fixed goal, instance 0
//! cargo run --release --example controller -- 3 200   # instance 3, at most 200 ticks
//! ```
//!
//! The robot here is PushT's dynamic execution world (rapier2d with momentum, perturbed
//! friction and mass, pusher noise): the planner's quasi-static model is not the world it acts
//! in, as on a real robot.

use pachs::domain::execution::ExecutionWorld;
use pachs::domain::pusht::execution::{PushTDynamicWorld, PushTMismatch};
use pachs::domain::pusht::{instance, PushTDomain, Variant};
use pachs::domain::Domain;
use pachs::planner::{BudgetSpec, PlanRequest, Planner, PlannerConfig};
use std::time::{Duration, Instant};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let id: u64 = args.get(1).map_or(Ok(0), |s| s.parse())?;
    let ticks: usize = args.get(2).map_or(Ok(300), |s| s.parse())?;
    let period = Duration::from_millis(100);
    // Plan for at most 70 ms of each 100 ms tick: the rest is for acting and slack.
    let deadline = 0.07;

    let planner = Planner::new(PlannerConfig::default())?;
    let cfg = instance(Variant::Fixed, id);
    let domain = PushTDomain::new(cfg.clone())?;
    let mut robot = PushTDynamicWorld::new(PushTMismatch::default())?;
    let mut state = robot.reset(&domain, &domain.start());
    let mut late = 0;
    for tick in 0..ticks {
        let t0 = Instant::now();
        if domain.is_goal(&state) {
            println!("goal reached after {tick} ticks ({} late)", late);
            return Ok(());
        }
        let mut req = PlanRequest::new("pusht");
        req.pusht = Some(cfg.clone());
        req.start = Some(domain.state_to_vec(&state));
        req.params = Some(serde_json::json!({"threads": 2}));
        req.budget = BudgetSpec {
            time_limit_s: Some(deadline),
            ..BudgetSpec::default()
        };
        let report = planner.plan(&req, None)?;
        let actions: Vec<Vec<f32>> = serde_json::from_value(report["plan"]["actions"].clone())?;
        let Some(a) = actions.first() else {
            println!("tick {tick}: no action found, holding");
            std::thread::sleep(period.saturating_sub(t0.elapsed()));
            continue;
        };
        state = robot.execute(&domain, a)?.0;
        if tick % 10 == 0 {
            println!(
                "tick {tick:3}: {} in {:.0} ms, overlap {:.3}",
                report["status"].as_str().unwrap_or("?"),
                report["planning_time_s"].as_f64().unwrap_or(0.0) * 1e3,
                domain.overlap(&state)
            );
        }
        match period.checked_sub(t0.elapsed()) {
            Some(rest) => std::thread::sleep(rest),
            None => late += 1,
        }
    }
    println!(
        "stopped after {ticks} ticks, overlap {:.3} ({late} ticks late)",
        domain.overlap(&state)
    );
    Ok(())
}
