//! The edge OPEN list, CLOSED, g-values and parents, shared by the edge-based searches.
//!
//! OPEN holds *edges*, not states (as in ePA*SE and PACHS):
//! * an expansion edge `(s, dummy)` means "state s is ready for action generation";
//! * an evaluation edge `(s, a)` means "simulate a from s".
//!
//! Priorities are `f64` under a total order ([`f64::total_cmp`]); ties break by insertion order
//! (a global sequence number), so a single-threaded search is deterministic.

use crate::domain::StateKey;
use crate::search::Plan;
use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};

/// Index of a node in the [`SearchGraph`].
pub type NodeId = usize;

/// What an edge in OPEN asks a worker to do.
#[derive(Clone, Debug)]
pub enum EdgeKind {
    /// `(s, dummy)`: generate actions for the source node.
    Expansion,
    /// `(s, a)`: evaluate `action` from the source node; `h` is its heuristic value
    /// (for PACHS, the critic's cost-to-go `Q(s, a)`).
    Evaluation {
        /// The action to simulate.
        action: Vec<f32>,
        /// The edge's heuristic value.
        h: f64,
    },
}

/// An edge in OPEN.
#[derive(Clone, Debug)]
pub struct Edge {
    /// Priority (lower first).
    pub f: f64,
    /// Insertion order (lower first on ties).
    pub seq: u64,
    /// Source node.
    pub node: NodeId,
    /// What to do with it.
    pub kind: EdgeKind,
}

impl PartialEq for Edge {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Edge {}
impl PartialOrd for Edge {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Edge {
    /// Reversed, so that [`BinaryHeap`] (a max-heap) pops the lowest `(f, seq)` first.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| other.seq.cmp(&self.seq))
    }
}

/// A min-priority queue of edges with insertion-order tie-breaking, optionally
/// epsilon-greedy ([`OpenList::with_exploration`]).
#[derive(Debug, Default)]
pub struct OpenList {
    heap: BinaryHeap<Edge>,
    next_seq: u64,
    peak: usize,
    explore: Option<Explore>,
}

/// Epsilon-greedy selection: each choice takes a uniformly random edge of OPEN with
/// probability `epsilon` instead of the best (Valenzano, Sturtevant, Schaeffer and Xie,
/// "A comparison of knowledge-based GBFS enhancements and knowledge-free exploration", ICAPS
/// 2014). The random edge is copied out and its entry stays in the heap, marked taken, until
/// it reaches the top or taken entries are half the heap, when they are dropped.
#[derive(Debug)]
struct Explore {
    epsilon: f64,
    rng: u64,
    /// Sequence numbers of edges taken out of order whose entries are still in the heap.
    taken: std::collections::HashSet<u64>,
    /// The edge chosen at random by the last `peek`, which the next `pop` returns.
    chosen: Option<Edge>,
    /// Whether the next `pop`'s choice is drawn already (by a `peek`): one draw per pop.
    decided: bool,
    /// Choices that took a random edge.
    random_picks: u64,
}

impl Explore {
    /// SplitMix64: the next uniform `u64`.
    fn next(&mut self) -> u64 {
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        crate::search::splitmix_finalise(self.rng)
    }
    /// A uniform draw in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl OpenList {
    /// An empty list.
    pub fn new() -> Self {
        OpenList::default()
    }
    /// An empty list that, with probability `epsilon` per choice, offers a uniformly random
    /// edge instead of the best one (`seed` draws the choices: a one-thread search stays
    /// repeatable). `epsilon` 0 is [`OpenList::new`]. Precondition: `0 <= epsilon <= 1`.
    pub fn with_exploration(epsilon: f64, seed: u64) -> Self {
        debug_assert!((0.0..=1.0).contains(&epsilon));
        OpenList {
            explore: (epsilon > 0.0).then(|| Explore {
                epsilon,
                rng: seed,
                taken: Default::default(),
                chosen: None,
                decided: false,
                random_picks: 0,
            }),
            ..OpenList::default()
        }
    }
    /// Choices that offered a random edge rather than the best (0 without exploration).
    pub fn random_picks(&self) -> u64 {
        self.explore.as_ref().map_or(0, |e| e.random_picks)
    }
    /// Exploration only: drops taken entries from the top of the heap, then, when the next
    /// pop's choice is not drawn yet, draws whether it takes a random edge and which.
    fn choose(&mut self) {
        let Some(ex) = self.explore.as_mut() else {
            return;
        };
        while let Some(top) = self.heap.peek() {
            if ex.taken.remove(&top.seq) {
                self.heap.pop();
            } else {
                break;
            }
        }
        // Taken entries that never reach the top (random picks of poor edges) would crowd the
        // heap's array, and the random draws below: rebuild without them when they are half.
        if ex.taken.len() * 2 > self.heap.len() {
            let taken = std::mem::take(&mut ex.taken);
            self.heap.retain(|e| !taken.contains(&e.seq));
        }
        if ex.decided {
            return;
        }
        ex.decided = true;
        if self.heap.len() < 2 || ex.unit() >= ex.epsilon {
            return;
        }
        // A uniformly random entry of the heap's array; taken ones (at most half, see above)
        // are redrawn a few times. Every taken seq is still in the heap.
        if self.heap.len() - ex.taken.len() < 2 {
            return;
        }
        for _ in 0..8 {
            let i = (ex.next() % self.heap.len() as u64) as usize;
            let e = &self.heap.as_slice()[i];
            if !ex.taken.contains(&e.seq) {
                ex.taken.insert(e.seq);
                ex.chosen = Some(e.clone());
                ex.random_picks += 1;
                return;
            }
        }
    }
    /// Pushes an edge with priority `f` (must not be NaN; callers filter).
    pub fn push(&mut self, f: f64, node: NodeId, kind: EdgeKind) {
        debug_assert!(!f.is_nan());
        let seq = self.next_seq;
        self.next_seq += 1;
        self.heap.push(Edge { f, seq, node, kind });
        self.peak = self.peak.max(self.len());
    }
    /// The edge [`OpenList::pop`] removes next, without removing it: the best, or with
    /// exploration sometimes a random one (chosen here, so `peek` and `pop` agree).
    pub fn peek(&mut self) -> Option<&Edge> {
        self.choose();
        match self.explore.as_ref().and_then(|e| e.chosen.as_ref()) {
            Some(e) => Some(e),
            None => self.heap.peek(),
        }
    }
    /// Removes and returns the edge [`OpenList::peek`] shows (a random choice stays chosen
    /// across pushes; a best-edge choice is the best at the time of the pop, as without
    /// exploration).
    pub fn pop(&mut self) -> Option<Edge> {
        self.choose();
        let chosen = self.explore.as_mut().and_then(|e| {
            e.decided = false;
            e.chosen.take()
        });
        chosen.or_else(|| self.heap.pop())
    }
    /// Number of edges.
    pub fn len(&self) -> usize {
        match &self.explore {
            Some(e) => self.heap.len() - e.taken.len() + usize::from(e.chosen.is_some()),
            None => self.heap.len(),
        }
    }
    /// Whether OPEN is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Largest size reached.
    pub fn peak(&self) -> usize {
        self.peak
    }
}

/// A search node: one lattice cell's representative state.
#[derive(Clone, Debug)]
pub struct Node<S> {
    /// The state (the one reached by the current best parent edge).
    pub state: S,
    /// Best known cost from the start.
    pub g: f64,
    /// Parent node and the edge's action, cost and the heuristic it was ranked by; `None` for
    /// the start.
    pub parent: Option<(NodeId, Vec<f32>, f64, f64)>,
    /// Whether the node has been expanded (CLOSED). A closed node's parent never changes.
    pub closed: bool,
    /// The domain's distance to goal, for choosing the best partial plan.
    pub distance_to_goal: f64,
    /// The heuristic its expansion edge was pushed with (for a re-expansion).
    pub h: f64,
    /// Progressive widening: evaluation edges of its latest expansion still unevaluated, how
    /// many of those created or improved a successor, and how many times it was re-expanded.
    pub widening: Widening,
}

/// The progressive-widening counters of a node (see [`Node::widening`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Widening {
    /// Evaluation edges of the latest expansion not yet evaluated.
    pub pending: u32,
    /// Of the latest expansion's evaluated edges, those that created or improved a successor.
    pub fresh: u32,
    /// Expansions done beyond the first.
    pub round: u32,
    /// Whether an expansion edge for another round is in OPEN.
    pub reopened: bool,
    /// Whether the expansion edge in OPEN is a recovery expansion (OPEN ran empty before the
    /// budget: fresh samples plus the generator's fallback actions).
    pub recovery: bool,
    /// Whether the node has had its one recovery expansion.
    pub recovered: bool,
}

/// A successor reached by an evaluated edge, as [`SearchGraph::relax`] takes it.
#[derive(Clone, Debug)]
pub struct Arrival<S> {
    /// The successor's lattice cell.
    pub key: StateKey,
    /// The successor state.
    pub state: S,
    /// Its cost from the start through this edge.
    pub g: f64,
    /// The edge's source node.
    pub parent: NodeId,
    /// The edge's action.
    pub action: Vec<f32>,
    /// The edge's cost.
    pub cost: f64,
    /// The successor's distance to goal.
    pub distance_to_goal: f64,
    /// The heuristic the edge was ranked by (PACHS: its `Q(s, a)` cost-to-go).
    pub edge_h: f64,
}

/// Nodes, the key index (CLOSED and g live on the nodes) and plan extraction.
#[derive(Debug)]
pub struct SearchGraph<S> {
    nodes: Vec<Node<S>>,
    index: HashMap<StateKey, NodeId>,
    best: NodeId,
    /// The node closest to the goal other than the start (`None` while there is none).
    best_moved: Option<NodeId>,
}

impl<S: Clone> SearchGraph<S> {
    /// A graph holding the start node (id 0).
    pub fn new(start: S, key: StateKey, distance_to_goal: f64) -> Self {
        let mut index = HashMap::new();
        index.insert(key, 0);
        SearchGraph {
            nodes: vec![Node {
                state: start,
                g: 0.0,
                parent: None,
                closed: false,
                distance_to_goal,
                h: 0.0,
                widening: Widening::default(),
            }],
            index,
            best: 0,
            best_moved: None,
        }
    }
    /// The node `id`.
    pub fn node(&self, id: NodeId) -> &Node<S> {
        &self.nodes[id]
    }
    /// Mutable access to node `id`.
    pub fn node_mut(&mut self, id: NodeId) -> &mut Node<S> {
        &mut self.nodes[id]
    }
    /// The node of `key`, if any.
    pub fn lookup(&self, key: &StateKey) -> Option<NodeId> {
        self.index.get(key).copied()
    }
    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }
    /// Whether the graph is empty (never: it holds the start).
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }
    /// The node closest to the goal so far (ties: lower g).
    pub fn best(&self) -> NodeId {
        self.best
    }

    /// The node closest to the goal other than the start (ties: lower g), if any: the end of
    /// the best partial plan that moves at all (a search from a state every move leads away
    /// from still answers with a move).
    pub fn best_moved(&self) -> Option<NodeId> {
        self.best_moved
    }

    fn consider_best(&mut self, id: NodeId) {
        let better = |a: &Node<S>, b: &Node<S>| {
            a.distance_to_goal < b.distance_to_goal
                || (a.distance_to_goal == b.distance_to_goal && a.g < b.g)
        };
        if better(&self.nodes[id], &self.nodes[self.best]) {
            self.best = id;
        }
        if id != 0
            && self
                .best_moved
                .is_none_or(|m| m == id || better(&self.nodes[id], &self.nodes[m]))
        {
            self.best_moved = Some(id);
        }
    }

    /// Records that `r.parent --r.action (r.cost)--> r.state` reaches `r.key` with
    /// cost-from-start `r.g`. Returns the node id if this created the node or improved its g
    /// (the caller then pushes its expansion edge), `None` if the node is closed or not improved.
    pub fn relax(&mut self, r: Arrival<S>) -> Option<NodeId> {
        let Arrival {
            key,
            state,
            g,
            parent,
            action,
            cost,
            distance_to_goal,
            edge_h,
        } = r;
        match self.index.get(&key).copied() {
            Some(id) => {
                let n = &mut self.nodes[id];
                if n.closed || g >= n.g {
                    return None;
                }
                n.state = state;
                n.g = g;
                n.parent = Some((parent, action, cost, edge_h));
                n.distance_to_goal = distance_to_goal;
                self.consider_best(id);
                Some(id)
            }
            None => {
                let id = self.nodes.len();
                self.nodes.push(Node {
                    state,
                    g,
                    parent: Some((parent, action, cost, edge_h)),
                    closed: false,
                    distance_to_goal,
                    h: 0.0,
                    widening: Widening::default(),
                });
                self.index.insert(key, id);
                self.consider_best(id);
                Some(id)
            }
        }
    }

    /// Records a successor that satisfies the goal: like [`SearchGraph::relax`], but when the
    /// successor's cell is already known and closed (or not improved), the goal state is kept
    /// as a node of its own outside the key index instead of being dropped as a duplicate, so
    /// the goal test always wins over duplicate detection. Returns the goal node.
    pub fn add_goal(&mut self, r: Arrival<S>) -> NodeId {
        let detached = Node {
            state: r.state.clone(),
            g: r.g,
            parent: Some((r.parent, r.action.clone(), r.cost, r.edge_h)),
            closed: true,
            distance_to_goal: r.distance_to_goal,
            h: 0.0,
            widening: Widening::default(),
        };
        if let Some(id) = self.relax(r) {
            return id;
        }
        let id = self.nodes.len();
        self.nodes.push(detached);
        self.consider_best(id);
        id
    }

    /// The plan from the start to node `id`, following parents.
    pub fn path(&self, id: NodeId) -> Plan<S> {
        self.path_and_heuristic(id).0
    }

    /// [`SearchGraph::path`] with the heuristic each of its edges was ranked by (one per
    /// action, start first).
    pub fn path_and_heuristic(&self, id: NodeId) -> (Plan<S>, Vec<f64>) {
        let mut states = Vec::new();
        let mut actions = Vec::new();
        let mut costs = Vec::new();
        let mut heuristic = Vec::new();
        let mut cur = id;
        // Parents always point to closed nodes, and closed nodes never change parent, so this
        // walk is acyclic; the bound is a guard against a bug turning it into a hang.
        for _ in 0..=self.nodes.len() {
            let n = &self.nodes[cur];
            states.push(n.state.clone());
            match &n.parent {
                Some((p, a, c, h)) => {
                    actions.push(a.clone());
                    costs.push(*c);
                    heuristic.push(*h);
                    cur = *p;
                }
                None => break,
            }
        }
        states.reverse();
        actions.reverse();
        costs.reverse();
        heuristic.reverse();
        let plan = Plan {
            states,
            actions,
            costs,
        };
        (plan, heuristic)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pops_lowest_f_then_insertion_order() {
        let mut open = OpenList::new();
        open.push(2.0, 0, EdgeKind::Expansion);
        open.push(1.0, 1, EdgeKind::Expansion);
        open.push(1.0, 2, EdgeKind::Expansion);
        open.push(f64::INFINITY, 3, EdgeKind::Expansion);
        open.push(-0.0, 4, EdgeKind::Expansion);
        let order: Vec<_> = std::iter::from_fn(|| open.pop()).map(|e| e.node).collect();
        assert_eq!(order, vec![4, 1, 2, 0, 3]);
        assert_eq!(open.peak(), 5);
    }

    #[test]
    fn relax_improves_open_nodes_only() {
        let k = |i| StateKey(vec![i]);
        let mut g = SearchGraph::new(0u32, k(0), 5.0);
        assert_eq!(
            g.relax(Arrival {
                key: k(1),
                state: 1,
                g: 2.0,
                parent: 0,
                action: vec![],
                cost: 2.0,
                distance_to_goal: 3.0,
                edge_h: 1.5
            }),
            Some(1)
        );
        assert_eq!(
            g.relax(Arrival {
                key: k(1),
                state: 11,
                g: 3.0,
                parent: 0,
                action: vec![],
                cost: 3.0,
                distance_to_goal: 3.0,
                edge_h: 2.5
            }),
            None,
            "worse g is ignored"
        );
        assert_eq!(
            g.relax(Arrival {
                key: k(1),
                state: 12,
                g: 1.0,
                parent: 0,
                action: vec![],
                cost: 1.0,
                distance_to_goal: 3.0,
                edge_h: 3.5
            }),
            Some(1)
        );
        assert_eq!(g.node(1).state, 12);
        g.node_mut(1).closed = true;
        assert_eq!(
            g.relax(Arrival {
                key: k(1),
                state: 13,
                g: 0.5,
                parent: 0,
                action: vec![],
                cost: 0.5,
                distance_to_goal: 3.0,
                edge_h: 4.5
            }),
            None,
            "closed nodes are never reopened"
        );
        assert_eq!(g.best(), 1);
        let p = g.path(1);
        assert_eq!(p.states, vec![0, 12]);
        assert_eq!(p.cost(), 1.0);
        // The heuristic along the path is the improving edge's, not the first or last offered.
        assert_eq!(g.path_and_heuristic(1).1, vec![3.5]);
        assert!(g.path_and_heuristic(0).1.is_empty());
        // A goal reached in the closed cell 1 is kept as a detached node with its own edge's
        // value, after the parent's.
        let goal = g.add_goal(Arrival {
            key: k(1),
            state: 14,
            g: 9.0,
            parent: 1,
            action: vec![],
            cost: 8.0,
            distance_to_goal: 0.0,
            edge_h: 7.25,
        });
        assert_ne!(goal, 1, "a detached node, not the closed cell's");
        assert_eq!(g.path(goal).states, vec![0, 12, 14]);
        assert_eq!(g.path_and_heuristic(goal).1, vec![3.5, 7.25]);
    }
}
