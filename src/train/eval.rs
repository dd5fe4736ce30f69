//! Evaluation of a trained model: the actor's single rollout (mean action) on test instances,
//! and whether the critic is a useful heuristic (Spearman correlation of its cost-to-go with the
//! realised cost of the rollout from the same state).

use crate::domain::Domain;
use crate::policy::network::NetworkProposer;
use crate::policy::{Locked, ProposerHandle};
use crate::search::rollout::{SingleRollout, SingleRolloutConfig};
use crate::search::Budget;
use serde::{Deserialize, Serialize};

/// What [`evaluate`] reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Instances rolled out.
    pub episodes: usize,
    /// Rollouts that reached the goal (re-checked by replay in the rollout).
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Mean cost of the successful rollouts.
    pub mean_cost_solved: Option<f64>,
    /// Rollout horizon.
    pub horizon: usize,
    /// Spearman rank correlation between the critic's cost-to-go of the action taken and the
    /// realised cost from that state to the goal, over every state of the successful rollouts
    /// (`None` with fewer than 3 such states).
    pub spearman: Option<f64>,
    /// States the correlation was computed on.
    pub spearman_states: usize,
}

/// Ranks with ties averaged (1-based).
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|a, b| v[*a].total_cmp(&v[*b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for k in i..=j {
            r[idx[k]] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation (Pearson on average ranks); `None` if either side is constant
/// or there are fewer than 3 pairs.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    assert_eq!(x.len(), y.len());
    if x.len() < 3 {
        return None;
    }
    let (rx, ry) = (ranks(x), ranks(y));
    let n = x.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let cov: f64 = rx.iter().zip(&ry).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = rx.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = ry.iter().map(|b| (b - my).powi(2)).sum();
    if vx == 0.0 || vy == 0.0 {
        return None;
    }
    Some(cov / (vx * vy).sqrt())
}

/// The critic's cost-to-go of every state of `plan` for the action the plan takes there, and the
/// realised cost from that state to the plan's end: the pairs a Spearman correlation of the
/// critic as a heuristic is computed on. `None` if the proposer cannot score them.
pub fn critic_along<D: Domain>(
    domain: &D,
    plan: &crate::search::Plan<D::State>,
    proposer: &dyn ProposerHandle,
) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = plan.actions.len();
    if n == 0 {
        return Some((Vec::new(), Vec::new()));
    }
    let mut obs = Vec::new();
    let mut all_obs = Vec::with_capacity(n * domain.observation_dim());
    for s in &plan.states[..n] {
        domain.observe(s, &mut obs);
        all_obs.extend_from_slice(&obs);
    }
    let acts: Vec<f32> = plan.actions.iter().flatten().copied().collect();
    // One Q value per state: `n` observations, one action each.
    let q = proposer.q_values(&all_obs, n, &acts, 1).ok()?;
    Some((q.iter().map(|v| *v as f64).collect(), cost_to_go(plan)))
}

/// The realised cost from each state of `plan` to its end (one per action, start first).
pub fn cost_to_go<S>(plan: &crate::search::Plan<S>) -> Vec<f64> {
    let mut to_go = 0.0;
    let mut rest = vec![0.0; plan.costs.len()];
    for t in (0..plan.costs.len()).rev() {
        to_go += plan.costs[t];
        rest[t] = to_go;
    }
    rest
}

/// Rolls the mean action out on every domain (at most `horizon` steps) and measures the critic.
pub fn evaluate<D: Domain>(domains: &[D], proposer: NetworkProposer, horizon: usize) -> EvalReport {
    let handle = Locked::new(proposer);
    let rollout = SingleRollout::new(SingleRolloutConfig {
        horizon: horizon.max(1),
    })
    .expect("positive horizon");
    let (mut successes, mut costs) = (0usize, Vec::new());
    let (mut critic, mut realised) = (Vec::new(), Vec::new());
    for d in domains {
        let Ok(report) = rollout.plan(d, &handle, &Budget::unlimited()) else {
            continue;
        };
        if !report.outcome.is_solved() {
            continue;
        }
        successes += 1;
        let plan = report.outcome.plan();
        costs.push(plan.cost());
        if let Some((q, rest)) = critic_along(d, plan, &handle) {
            critic.extend(q);
            realised.extend(rest);
        }
    }
    EvalReport {
        episodes: domains.len(),
        successes,
        success_rate: successes as f64 / domains.len().max(1) as f64,
        mean_cost_solved: (!costs.is_empty())
            .then(|| costs.iter().sum::<f64>() / costs.len() as f64),
        horizon,
        spearman: spearman(&critic, &realised),
        spearman_states: critic.len(),
    }
}
