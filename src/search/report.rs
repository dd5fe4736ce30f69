//! One search's report in the forms the command line and the service print: the JSON object of
//! `pachs plan --json` (and of `POST /v1/plan`'s answer) and a one-line human summary.

use super::SearchReport;
use crate::domain::Domain;
use serde_json::json;

/// The JSON object `pachs plan --json` prints for one search.
pub fn report_json<D: Domain>(domain: &D, report: &SearchReport<D::State>) -> serde_json::Value {
    let plan = report.outcome.plan();
    let s = &report.stats;
    json!({
        "domain": domain.name(),
        "algorithm": s.algorithm,
        "status": report.outcome.status().as_str(),
        "solved": report.outcome.is_solved(),
        "cost": plan.cost(),
        "steps": plan.steps(),
        "final_distance_to_goal": domain.distance_to_goal(plan.last()),
        "planning_time_s": s.wall_time_s,
        "expansions": s.expansions,
        "edges_evaluated": s.edges_evaluated,
        "edges_per_expansion": s.edges_per_expansion(),
        "threads": s.threads,
        "start": domain.state_to_vec(&domain.start()),
        "goal": domain.goal(),
        "plan": {
            "states": plan.states.iter().map(|x| domain.state_to_vec(x)).collect::<Vec<_>>(),
            "actions": plan.actions,
            "costs": plan.costs,
            "heuristic": report.plan_heuristic,
        },
        "stats": s,
    })
}

/// A short human summary of one search.
pub fn report_summary<D: Domain>(domain: &D, report: &SearchReport<D::State>) -> String {
    let plan = report.outcome.plan();
    let s = &report.stats;
    format!(
        "{} on {}: {} — cost {:.3} in {} steps (distance to goal {:.3}); {} expansions, {} edges evaluated ({:.2}/expansion), {} threads, {:.3} s",
        s.algorithm,
        domain.name(),
        report.outcome.status().as_str(),
        plan.cost(),
        plan.steps(),
        domain.distance_to_goal(plan.last()),
        s.expansions,
        s.edges_evaluated,
        s.edges_per_expansion(),
        s.threads,
        s.wall_time_s
    )
}
