//! ePA*SE (Edge-based Parallel A* for Slow Evaluations) with motion primitives and a hand-made
//! heuristic: the classical baseline PACHS is measured against.
//!
//! Same edge OPEN, dummy edges and lock-free evaluation as PACHS ([`super::engine`]); the
//! actions are the domain's fixed [`MotionPrimitives`] and every evaluation edge from `s` has the
//! priority of its source, `g(s) + w * h(s)`, with the domain's hand-made heuristic `h`.
//!
//! Simplification, stated: the original ePA*SE also delays an edge until it is independent of
//! the edges being evaluated by other threads (which preserves its bounded-suboptimality
//! guarantee). This implementation, like PACHS here, does not perform that check: plans are
//! valid and verified, but their cost carries no `w`-bound with more than one thread.

use super::engine::{self, EdgeGenerator, EngineParams};
use super::open::NodeId;
use super::{check_positive, check_weight, Budget, SearchError, SearchReport, Stats};
use crate::domain::{Domain, MotionPrimitives};
use serde::{Deserialize, Serialize};

/// Parameters of ePA*SE.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EpaseConfig {
    /// Worker threads (at least 1).
    pub threads: usize,
    /// Heuristic weight (finite, non-negative).
    pub w: f64,
}

impl Default for EpaseConfig {
    fn default() -> Self {
        EpaseConfig { threads: 4, w: 2.0 }
    }
}

/// The ePA*SE planner.
#[derive(Clone, Debug)]
pub struct Epase {
    config: EpaseConfig,
}

impl Epase {
    /// Validates `config` and builds the planner.
    pub fn new(config: EpaseConfig) -> Result<Self, SearchError> {
        check_positive("threads", config.threads)?;
        check_weight(config.w)?;
        Ok(Epase { config })
    }

    /// Plans on `domain` from its start state with the domain's motion primitives
    /// ([`Domain::motion_primitives`]; a domain without them is refused).
    pub fn plan<D: Domain>(
        &self,
        domain: &D,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        let Some(moves) = domain.motion_primitives() else {
            return Err(SearchError::InvalidParameter {
                name: "primitives",
                reason: format!(
                    "ePA*SE plans with a domain's motion primitives; `{}` has none",
                    domain.name()
                ),
            });
        };
        let primitives = moves.primitives();
        if primitives.is_empty() {
            return Err(SearchError::InvalidParameter {
                name: "primitives",
                reason: "the domain offers no motion primitives".into(),
            });
        }
        let bounds = domain.action_bounds();
        if let Some(p) = primitives.iter().find(|p| !bounds.contains(p)) {
            return Err(SearchError::InvalidParameter {
                name: "primitives",
                reason: format!("primitive {p:?} is outside the action bounds"),
            });
        }
        let generator = PrimitiveGenerator { moves, primitives };
        let params = EngineParams {
            threads: self.config.threads,
            w: self.config.w,
            algorithm: "epase",
            step_cost: 0.0,
            widen: 0,
            in_flight: 0,
            epsilon: 0.0,
            seed: 0,
            // The primitives are the same every round: nothing new to recover.
            recover: false,
        };
        super::drive(domain, None, || {
            engine::run(domain, &generator, &params, budget, &[])
        })
    }
}

/// The domain's primitives from every state, each ranked by the domain's heuristic.
struct PrimitiveGenerator<'a, S> {
    moves: &'a dyn MotionPrimitives<State = S>,
    primitives: Vec<Vec<f32>>,
}

impl<D: Domain> EdgeGenerator<D> for PrimitiveGenerator<'_, D::State> {
    fn generate(
        &self,
        _domain: &D,
        state: &D::State,
        _node: NodeId,
        _round: u32,
        stats: &mut Stats,
    ) -> Result<Vec<(Vec<f32>, f64)>, SearchError> {
        let h = self.moves.heuristic(state);
        if !h.is_finite() {
            stats.nan_proposals_dropped += self.primitives.len() as u64;
            return Ok(Vec::new());
        }
        Ok(self
            .primitives
            .iter()
            .map(|p| (p.clone(), h.max(0.0)))
            .collect())
    }

    fn successor_h(&self, _domain: &D, next: &D::State, _edge_h: f64, _cost: f64) -> f64 {
        self.moves.heuristic(next).max(0.0)
    }
}
