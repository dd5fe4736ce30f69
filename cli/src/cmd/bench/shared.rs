//! Helpers several benches use: the per-algorithm tally and its JSON row, the median, timing by
//! best of several passes, and printing a report as pretty JSON.

use serde_json::json;

/// What a bench accumulates over a set of searches with one algorithm.
#[derive(Default)]
pub(crate) struct Tally {
    instances: u64,
    solved: u64,
    /// Indices (in the order searched) of the solved instances.
    solved_instances: Vec<u64>,
    pub(super) edges: u64,
    expansions: u64,
    cost_solved: f64,
    pub(super) time_s: f64,
    /// Planning time of every search, seconds.
    times: Vec<f64>,
    /// Edges taken at random instead of the best (PACHS with epsilon-greedy OPEN).
    random_picks: u64,
}

impl Tally {
    /// Adds one search's report.
    pub(super) fn add<S>(&mut self, r: &pachs::SearchReport<S>) {
        if r.outcome.is_solved() {
            self.solved_instances.push(self.instances);
        }
        self.instances += 1;
        self.solved += r.outcome.is_solved() as u64;
        self.edges += r.stats.edges_evaluated;
        self.expansions += r.stats.expansions;
        self.time_s += r.stats.wall_time_s;
        self.times.push(r.stats.wall_time_s);
        self.random_picks += r.stats.random_picks;
        if r.outcome.is_solved() {
            self.cost_solved += r.outcome.plan().cost();
        }
    }

    /// `solved`, `instances`, `edges_per_expansion`, `mean_edges_evaluated`,
    /// `mean_planning_time_s`, `mean_cost_solved` (null when nothing was solved),
    /// `solved_instances`, `random_picks` (summed over the searches).
    pub(super) fn json(&self) -> serde_json::Value {
        let n = self.instances.max(1) as f64;
        json!({
            "solved": self.solved,
            "solved_instances": self.solved_instances,
            "instances": self.instances,
            "edges_per_expansion": self.edges as f64 / self.expansions.max(1) as f64,
            "mean_edges_evaluated": self.edges as f64 / n,
            "mean_planning_time_s": self.time_s / n,
            "median_planning_time_s": median(&self.times),
            "mean_cost_solved": (self.solved > 0).then(|| self.cost_solved / self.solved as f64),
            "random_picks": self.random_picks,
        })
    }
}

/// The median of `v` (0 when empty).
pub(crate) fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        0.5 * (s[m - 1] + s[m])
    }
}

/// `tally.json()` with extra fields in front.
pub(crate) fn tally_row(extra: serde_json::Value, tally: &Tally) -> serde_json::Value {
    let mut row = extra;
    if let (Some(r), serde_json::Value::Object(t)) = (row.as_object_mut(), tally.json()) {
        r.extend(t);
    }
    row
}

/// Runs `f` `passes` times (at least once); the shortest pass in seconds and the last pass's
/// result.
pub(super) fn best_of<T>(passes: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..passes.max(1) {
        let t0 = std::time::Instant::now();
        last = Some(f());
        best = best.min(t0.elapsed().as_secs_f64());
    }
    (best, last.expect("at least one pass"))
}

/// Prints `report` as pretty JSON on stdout.
pub(super) fn print_json(report: &impl serde::Serialize) {
    println!(
        "{}",
        serde_json::to_string_pretty(report).expect("a report serialises")
    );
}
