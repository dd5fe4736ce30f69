//! Where an expansion's actions come from: the [`EdgeGenerator`] that PACHS and ePA*SE each
//! implement, and the [`PendingActions`] of an asynchronous expansion.

use crate::domain::Domain;
use crate::search::open::NodeId;
use crate::search::{SearchError, Stats};
use std::time::Duration;

/// The actions of an expansion, each with its heuristic value `h(s, a)`.
pub type Edges = Vec<(Vec<f32>, f64)>;

/// Where the actions of an expansion and their heuristic values come from.
pub trait EdgeGenerator<D: Domain>: Sync {
    /// The actions to try from `state` (node `node`; `round` is 0 for its first expansion and
    /// counts its progressive-widening re-expansions, so a sampling generator draws fresh
    /// actions each round), each with its heuristic value `h(s, a)` (finite, non-negative).
    /// Non-finite proposals must be dropped here and counted in `stats.nan_proposals_dropped`.
    fn generate(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
        stats: &mut Stats,
    ) -> Result<Vec<(Vec<f32>, f64)>, SearchError>;

    /// The heuristic of a successor `next`, reached by an edge of heuristic value `edge_h` and
    /// cost `cost` (the domain's cost plus the search's per-edge `step_cost`).
    fn successor_h(&self, domain: &D, next: &D::State, edge_h: f64, cost: f64) -> f64;

    /// Extra actions of a recovery expansion (OPEN ran empty before the budget, see
    /// [`EngineParams::recover`](super::EngineParams::recover)) of `state`, whose expansion
    /// edge had heuristic `h`: each with its heuristic value. The default has none (the
    /// re-expansion then only draws fresh actions from [`EdgeGenerator::generate`]).
    fn recovery_actions(&self, _domain: &D, _state: &D::State, _h: f64) -> Edges {
        Vec::new()
    }

    /// Whether a recovery expansion can produce anything new (a generator whose actions are
    /// the same every round, and has no fallback actions, cannot: the search then stops when
    /// OPEN is empty, as before).
    fn can_recover(&self) -> bool {
        false
    }

    /// Starts generating the actions of an expansion and returns without waiting where they
    /// come later (asynchronous expansions, `EngineParams::in_flight > 0`). The default
    /// generates them now.
    fn begin(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
        stats: &mut Stats,
    ) -> Box<dyn PendingActions> {
        Box::new(Ready(Some(
            self.generate(domain, state, node, round, stats),
        )))
    }
}

/// The actions of an expansion on their way ([`EdgeGenerator::begin`]).
pub trait PendingActions: Send {
    /// The actions (as [`EdgeGenerator::generate`] returns them) once they have arrived, handed
    /// out once; waits up to `wait` for them (`Some(ZERO)`: not at all, `None`: however long
    /// it takes). Called with the search's lock held when `wait` is zero: it must not block.
    fn poll(
        &mut self,
        wait: Option<Duration>,
        stats: &mut Stats,
    ) -> Option<Result<Edges, SearchError>>;
}

/// Actions generated at once.
struct Ready(Option<Result<Edges, SearchError>>);

impl PendingActions for Ready {
    fn poll(&mut self, _: Option<Duration>, _: &mut Stats) -> Option<Result<Edges, SearchError>> {
        self.0.take()
    }
}
