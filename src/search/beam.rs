//! Beam search ranked by Q.
//!
//! Each layer: one batched proposer call samples `K` actions for each of the (at most `B`) beam
//! states; the `B * K` candidate edges are ranked by their cost-to-go `Q(s, a)` (lower first;
//! ties by beam slot, then sample order) and evaluated on `threads` threads; the valid
//! successors that reach a lattice cell not seen before form the next beam, best `B` by Q. The
//! search stops at the first layer that reaches the goal (taking the cheapest goal edge of that
//! layer), when a layer has no new successor ([`Outcome::NoSolution`]), at the horizon, or on
//! the budget. If the edge budget cannot cover a whole layer, the best-ranked candidates of the
//! layer are evaluated up to the budget.

use super::{
    check_positive, check_weight, mix_seed, panic_message, Budget, Limits, Outcome, Plan,
    SearchError, SearchReport, Stats, Status,
};
use crate::domain::{Domain, StateKey};
use crate::policy::{ProposeRequest, ProposerHandle};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

/// Parameters of [`BeamSearch`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BeamConfig {
    /// Beam width `B` (at least 1).
    pub width: usize,
    /// Samples per beam state `K` (at least 1).
    pub k: usize,
    /// Most layers (at least 1).
    pub horizon: usize,
    /// Threads evaluating a layer's edges (at least 1).
    pub threads: usize,
    /// Seed of the sampling.
    pub seed: u64,
    /// Whether the mean action is always among the `K`.
    pub include_mean: bool,
    /// Weight of `g(s)` in the ranking: candidates are ranked by `Q(s, a) + g_weight * g(s)`.
    /// 0 (the default) ranks by Q alone, as the paper's baseline does; 1 ranks by the
    /// estimated total cost.
    pub g_weight: f64,
}

impl Default for BeamConfig {
    fn default() -> Self {
        BeamConfig {
            width: 8,
            k: 8,
            horizon: 200,
            threads: 4,
            seed: 0,
            include_mean: true,
            g_weight: 0.0,
        }
    }
}

/// Beam search ranked by Q.
#[derive(Clone, Debug)]
pub struct BeamSearch {
    config: BeamConfig,
}

struct BeamNode<S> {
    state: S,
    g: f64,
    parent: Option<(usize, Vec<f32>, f64)>,
}

fn path<S: Clone>(nodes: &[BeamNode<S>], mut id: usize) -> Plan<S> {
    let mut plan = Plan {
        states: vec![],
        actions: vec![],
        costs: vec![],
    };
    loop {
        let n = &nodes[id];
        plan.states.push(n.state.clone());
        match &n.parent {
            Some((p, a, c)) => {
                plan.actions.push(a.clone());
                plan.costs.push(*c);
                id = *p;
            }
            None => break,
        }
    }
    plan.states.reverse();
    plan.actions.reverse();
    plan.costs.reverse();
    plan
}

impl BeamSearch {
    /// Validates `config`.
    pub fn new(config: BeamConfig) -> Result<Self, SearchError> {
        check_positive("width", config.width)?;
        check_positive("k", config.k)?;
        check_positive("horizon", config.horizon)?;
        check_positive("threads", config.threads)?;
        check_weight(config.g_weight)?;
        Ok(BeamSearch { config })
    }

    /// Runs the beam search from the domain's start.
    pub fn plan<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        super::drive(domain, Some(proposer), || {
            self.plan_unbatched(domain, proposer, budget)
        })
    }

    fn plan_unbatched<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        let start = domain.start();
        let cfg = &self.config;
        let limits = Limits::new(budget);
        let mut stats = Stats {
            algorithm: "beam".into(),
            threads: cfg.threads,
            ..Stats::default()
        };
        let mut nodes = vec![BeamNode {
            state: start.clone(),
            g: 0.0,
            parent: None,
        }];
        if domain.is_goal(&start) {
            return Ok(SearchReport::new(Outcome::Solved(Plan::at(start)), stats));
        }
        let mut seen: HashSet<StateKey> = HashSet::from([domain.state_key(&start)]);
        let mut beam = vec![0usize];
        // The node closest to the goal, and its distance.
        let mut best = (0usize, domain.distance_to_goal(&start));
        let mut status = Status::NoSolution;
        let mut solution = None;

        'layers: for layer in 0..cfg.horizon {
            if let Some(st) = limits.external_stop() {
                status = st;
                break;
            }
            if !limits.expansions_left(stats.expansions + beam.len() as u64 - 1)
                || !limits.edges_left(stats.edges_evaluated)
            {
                status = Status::BudgetExhausted;
                break;
            }
            let mut cands =
                self.propose_layer(domain, proposer, &nodes, &beam, layer, &mut stats)?;
            let mut truncated = false;
            if let Some(m) = limits.max_edges {
                let left = (m - stats.edges_evaluated) as usize;
                if cands.len() > left {
                    cands.truncate(left);
                    truncated = true;
                }
            }
            // Evaluate the layer in parallel, with no shared state but the read-only inputs.
            let t0 = Instant::now();
            let results = evaluate_all(domain, &nodes, &cands, cfg.threads)?;
            stats.evaluation_time_s += t0.elapsed().as_secs_f64();
            stats.edges_evaluated += cands.len() as u64;
            let (next_beam, goal) = self.admit_layer(
                domain,
                &mut nodes,
                &mut seen,
                &mut best,
                cands.into_iter().zip(results),
                &mut stats,
            );
            if let Some((_, id)) = goal {
                solution = Some(id);
                break 'layers;
            }
            if truncated {
                status = Status::BudgetExhausted;
                break;
            }
            if next_beam.is_empty() {
                status = Status::NoSolution;
                break;
            }
            beam = next_beam;
        }
        stats.wall_time_s = limits.start.elapsed().as_secs_f64();
        let outcome = match solution {
            Some(id) => Outcome::Solved(path(&nodes, id)),
            None => Outcome::new(status, path(&nodes, best.0)),
        };
        Ok(SearchReport::new(outcome, stats))
    }

    /// One layer's candidate edges: one batched proposer call for the whole beam (layer
    /// `layer`), each finite proposal ranked by `max(Q, 0) + g_weight * g` of its parent, best
    /// first (non-finite proposals dropped).
    fn propose_layer<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        nodes: &[BeamNode<D::State>],
        beam: &[usize],
        layer: usize,
        stats: &mut Stats,
    ) -> Result<Vec<Candidate>, SearchError> {
        let cfg = &self.config;
        let obs_dim = domain.observation_dim();
        let mut obs = Vec::with_capacity(beam.len() * obs_dim);
        let mut one = Vec::with_capacity(obs_dim);
        for &id in beam {
            domain.observe(&nodes[id].state, &mut one);
            obs.extend_from_slice(&one);
        }
        let seeds: Vec<u64> = beam
            .iter()
            .map(|&id| mix_seed(cfg.seed, (layer as u64) << 32 | id as u64))
            .collect();
        let req = ProposeRequest {
            observations: &obs,
            batch: beam.len(),
            k: cfg.k,
            include_mean: cfg.include_mean,
            seeds: &seeds,
        };
        let t0 = Instant::now();
        let props = proposer.propose(&req);
        stats.proposer_time_s += t0.elapsed().as_secs_f64();
        stats.proposer_calls += 1;
        let props = props?;
        stats.expansions += beam.len() as u64;
        // Candidates ranked by Q (non-finite proposals dropped).
        let mut cands: Vec<Candidate> = Vec::with_capacity(beam.len() * cfg.k);
        for (i, &id) in beam.iter().enumerate() {
            for j in 0..cfg.k {
                let (a, q) = (props.action(i, j), props.q(i, j));
                if !q.is_finite() || !a.iter().all(|x| x.is_finite()) {
                    stats.nan_proposals_dropped += 1;
                    continue;
                }
                let rank = (q as f64).max(0.0) + cfg.g_weight * nodes[id].g;
                cands.push((rank, id, a.to_vec()));
            }
        }
        stats.edges_generated += cands.len() as u64;
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(cands)
    }

    /// Admits a layer's candidates, each with its evaluation, best first: a goal always, any
    /// other successor while the next beam has room and its cell is new. Returns the next beam
    /// and the cheapest goal reached (its `g` and node); `best` follows the node closest to the
    /// goal (and its distance).
    fn admit_layer<D: Domain>(
        &self,
        domain: &D,
        nodes: &mut Vec<BeamNode<D::State>>,
        seen: &mut HashSet<StateKey>,
        best: &mut (usize, f64),
        layer: impl IntoIterator<Item = (Candidate, Evaluated<D::State>)>,
        stats: &mut Stats,
    ) -> (Vec<usize>, Option<(f64, usize)>) {
        let cfg = &self.config;
        let mut next_beam = Vec::with_capacity(cfg.width);
        let mut goal: Option<(f64, usize)> = None;
        for ((_, parent, action), t) in layer {
            let Some(t) = t else {
                stats.invalid_edges += 1;
                continue;
            };
            let key = domain.state_key(&t.next);
            let is_goal = domain.is_goal(&t.next);
            if !is_goal && (next_beam.len() >= cfg.width || seen.contains(&key)) {
                stats.duplicate_successors += 1;
                continue;
            }
            let g = nodes[parent].g + t.cost;
            let d = domain.distance_to_goal(&t.next);
            nodes.push(BeamNode {
                state: t.next,
                g,
                parent: Some((parent, action, t.cost)),
            });
            let id = nodes.len() - 1;
            if d < best.1 {
                *best = (id, d);
            }
            if is_goal {
                if goal.is_none_or(|(gg, _)| g < gg) {
                    goal = Some((g, id));
                }
                continue;
            }
            seen.insert(key);
            next_beam.push(id);
        }
        (next_beam, goal)
    }
}

/// A candidate edge of a layer: its rank, its parent node, its action.
type Candidate = (f64, usize, Vec<f32>);

type Evaluated<S> = Option<crate::domain::Transition<S>>;

fn evaluate_all<D: Domain>(
    domain: &D,
    nodes: &[BeamNode<D::State>],
    cands: &[(f64, usize, Vec<f32>)],
    threads: usize,
) -> Result<Vec<Evaluated<D::State>>, SearchError> {
    let eval = |c: &(f64, usize, Vec<f32>)| {
        let t = domain.evaluate(&nodes[c.1].state, &c.2);
        (t.valid && t.cost.is_finite() && t.cost >= 0.0).then_some(t)
    };
    let threads = threads.min(cands.len()).max(1);
    let chunk = cands.len().div_ceil(threads).max(1);
    let parts: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = cands
            .chunks(chunk)
            .map(|part| {
                s.spawn(move || {
                    catch_unwind(AssertUnwindSafe(|| {
                        part.iter().map(eval).collect::<Vec<_>>()
                    }))
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join()).collect()
    });
    let mut out = Vec::with_capacity(cands.len());
    for p in parts {
        match p {
            Ok(Ok(v)) => out.extend(v),
            Ok(Err(payload)) | Err(payload) => {
                return Err(SearchError::WorkerPanicked(format!(
                    "in edge evaluation: {}",
                    panic_message(payload.as_ref())
                )))
            }
        }
    }
    Ok(out)
}
