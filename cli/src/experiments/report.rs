//! The report of a suite directory: a markdown table with the paper's numbers beside ours, and
//! SVG plots (success vs edge budget, success per variant, edges evaluated vs expansions,
//! planning-time distribution).

use super::suite::{read_results, Manifest, Mode, RunResult, SuiteError};
use pachs::domain::DomainKind;
use pachs::search::Algorithm;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The paper's success rates (percent), where it reports one: (table, domain, variant,
/// algorithm) → percent. Open loop at 100k edges; closed loop with a 3 s budget and a 10-action
/// horizon.
pub fn paper_success(table: &str, domain: &str, variant: &str, algo: Algorithm) -> Option<f64> {
    use Algorithm::*;
    use DomainKind::{PandaShelf, Pusht};
    let v = match (table, domain.parse::<DomainKind>().ok()?, variant, algo) {
        ("open", PandaShelf, _, Pachs) => 100.0,
        ("open", PandaShelf, _, Epase) => 100.0,
        ("open", PandaShelf, _, ParallelRollout) => 54.0,
        ("open", PandaShelf, _, Beam) => 39.0,
        ("open", Pusht, "fixed", SingleRollout) => 93.0,
        ("open", Pusht, "fixed", Pachs) => 100.0,
        ("open", Pusht, "random", SingleRollout) => 20.0,
        ("open", Pusht, "random", Pachs) => 100.0,
        ("open", Pusht, "obstacles", SingleRollout) => 7.0,
        ("open", Pusht, "obstacles", ParallelRollout) => 37.0,
        ("open", Pusht, "obstacles", Pachs) => 57.0,
        ("closed", Pusht, "fixed", Pachs) => 100.0,
        ("closed", Pusht, "random", Pachs) => 98.0,
        ("closed", Pusht, "obstacles", Pachs) => 37.0,
        ("closed", Pusht, "fixed", ParallelRollout) => 87.0,
        ("closed", Pusht, "random", ParallelRollout) => 80.0,
        ("closed", Pusht, "obstacles", ParallelRollout) => 21.0,
        ("closed", Pusht, "fixed", SingleRollout) => 90.0,
        ("closed", Pusht, "random", SingleRollout) => 22.0,
        ("closed", Pusht, "obstacles", SingleRollout) => 10.0,
        _ => return None,
    };
    Some(v)
}

/// The order of the paper's rows: Panda-Shelf, then PushT fixed, random, obstacles.
fn rank(domain: &str, variant: &str) -> usize {
    match (domain.parse::<DomainKind>(), variant) {
        (Ok(DomainKind::PandaShelf), _) => 0,
        (_, "fixed") => 1,
        (_, "random") => 2,
        (_, "obstacles") => 3,
        _ => 4,
    }
}

/// Successes and runs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cell {
    /// Runs that succeeded.
    pub solved: usize,
    /// Runs.
    pub runs: usize,
}

impl Cell {
    /// Success rate, percent.
    pub fn percent(&self) -> f64 {
        if self.runs == 0 {
            0.0
        } else {
            100.0 * self.solved as f64 / self.runs as f64
        }
    }
}

fn budget_of(r: &RunResult) -> Option<u64> {
    match r.spec.mode {
        Mode::Open { budget_edges } => Some(budget_edges),
        Mode::Closed { .. } => None,
    }
}

/// Success per (table, domain, variant, algorithm) at the open-loop budget of the suite (the
/// largest budget; sweep runs are excluded) and in closed loop.
pub fn cells(results: &[RunResult]) -> BTreeMap<(String, String, String, Algorithm), Cell> {
    let open_budget = results
        .iter()
        .filter(|r| r.spec.table == "open")
        .filter_map(budget_of)
        .max();
    let mut out: BTreeMap<_, Cell> = BTreeMap::new();
    for r in results {
        let table = match (&r.spec.mode, budget_of(r) == open_budget) {
            (Mode::Closed { .. }, _) => "closed",
            (Mode::Open { .. }, true) => "open",
            _ => continue,
        };
        let c = out
            .entry((
                table.to_string(),
                r.spec.domain.clone(),
                r.spec.variant.clone(),
                r.spec.algorithm,
            ))
            .or_default();
        c.runs += 1;
        c.solved += r.success as usize;
    }
    out
}

/// The markdown report.
pub fn markdown(manifest: &Manifest, results: &[RunResult]) -> String {
    let cells = cells(results);
    let mut s = String::new();
    let machine = results.first().map_or("—".into(), |r| r.machine.clone());
    let planning: f64 = results.iter().map(|r| r.planning_time_s).sum();
    s.push_str(&format!(
        "Suite `{}`: {} runs ({} instances per cell, {} search threads), machine: {machine}; planning time summed over runs: {:.0} s.\n\n",
        manifest.suite,
        results.len(),
        manifest.instances,
        manifest.threads,
        planning
    ));
    let open_budget = results
        .iter()
        .filter(|r| r.spec.table == "open")
        .filter_map(budget_of)
        .max()
        .unwrap_or(0);
    for (table, title) in [
        (
            "open",
            format!("Open loop, {open_budget}-edge budget: success %, ours (solved/runs) · paper"),
        ),
        (
            "closed",
            format!(
                "Closed loop (replanning in the `{}` execution world): success %, ours (solved/runs) · paper",
                manifest.world
            ),
        ),
    ] {
        success_table(&mut s, &cells, table, &title);
    }
    closed_detail_table(&mut s, manifest, results);
    sweep_table(&mut s, results);
    s
}

/// Appends the success table of `table` (`open` or `closed`) under `title`: one row per
/// (domain, variant) in the paper's order, one column per algorithm run, ours beside the
/// paper's; nothing when the table has no cell.
fn success_table(
    s: &mut String,
    cells: &BTreeMap<(String, String, String, Algorithm), Cell>,
    table: &str,
    title: &str,
) {
    let rows: Vec<(String, String)> = {
        let mut v: Vec<(String, String)> = cells
            .keys()
            .filter(|k| k.0 == table)
            .map(|k| (k.1.clone(), k.2.clone()))
            .collect();
        v.dedup();
        v.sort_by_key(|(d, var)| rank(d, var));
        v
    };
    if rows.is_empty() {
        return;
    }
    let algos: Vec<Algorithm> = Algorithm::ALL
        .into_iter()
        .filter(|a| cells.keys().any(|k| k.0 == table && k.3 == *a))
        .collect();
    s.push_str(&format!("**{title}**\n\n| | "));
    s.push_str(
        &algos
            .iter()
            .map(|a| a.name().to_string())
            .collect::<Vec<_>>()
            .join(" | "),
    );
    s.push_str(" |\n|---|");
    s.push_str(&"---|".repeat(algos.len()));
    s.push('\n');
    for (domain, variant) in rows {
        s.push_str(&format!("| {domain} {variant} |"));
        for a in &algos {
            let key = (table.to_string(), domain.clone(), variant.clone(), *a);
            let ours = cells.get(&key).map_or("—".into(), |c| {
                format!("{:.0} ({}/{})", c.percent(), c.solved, c.runs)
            });
            let paper = paper_success(table, &domain, &variant, *a)
                .map_or("—".into(), |p| format!("{p:.0}"));
            s.push_str(&format!(" {ours} · {paper} |"));
        }
        s.push('\n');
    }
    s.push('\n');
}

/// Appends the closed-loop detail table (how episodes ended, actions, searches, repairs, plan
/// decrease per cell and algorithm); nothing without closed-loop runs.
fn closed_detail_table(s: &mut String, manifest: &Manifest, results: &[RunResult]) {
    let closed = closed_details(results);
    if !closed.is_empty() {
        s.push_str(&format!(
            "**Closed loop in detail (`{}` world)**: how episodes ended, the median actions executed per solved episode, searches and plan repairs per episode, and how much each new plan is shorter than the last per executed action (1: plans are followed)\n\n| cell | algorithm | solved | ends | median actions (solved) | searches / episode | repairs / episode | plan decrease / action |\n|---|---|---|---|---|---|---|---|\n",
            manifest.world
        ));
        for ((d, v, a), c) in &closed {
            let ends = c
                .ends
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ");
            s.push_str(&format!(
                "| {d} {v} | {} | {}/{} | {ends} | {} | {:.1} | {:.1} | {} |\n",
                a.name(),
                c.solved,
                c.runs,
                c.median_solved_steps
                    .map_or("—".into(), |m| format!("{m:.0}")),
                c.searches as f64 / c.runs as f64,
                c.repairs as f64 / c.runs as f64,
                c.decrease.map_or("—".into(), |m| format!("{m:.2}")),
            ));
        }
        s.push('\n');
    }
}

/// Appends the success-vs-edge-budget table of the sweep (PushT obstacles), one row per
/// budget; nothing without sweep runs.
fn sweep_table(s: &mut String, results: &[RunResult]) {
    let sweep = sweep(results);
    if !sweep.is_empty() {
        s.push_str("**Success % vs edge budget, PushT obstacles**\n\n| budget |");
        let algos: Vec<Algorithm> = sweep.keys().copied().collect();
        for a in &algos {
            s.push_str(&format!(" {} |", a.name()));
        }
        s.push_str("\n|---|");
        s.push_str(&"---|".repeat(algos.len()));
        s.push('\n');
        let mut budgets: Vec<u64> = sweep.values().flat_map(|m| m.keys().copied()).collect();
        budgets.sort_unstable();
        budgets.dedup();
        for b in budgets {
            s.push_str(&format!("| {b} |"));
            for a in &algos {
                let c = sweep[a].get(&b).copied().unwrap_or_default();
                s.push_str(&format!(" {:.0} |", c.percent()));
            }
            s.push('\n');
        }
        s.push('\n');
    }
}

/// The closed-loop runs of one (domain, variant, algorithm) cell, in detail.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClosedCell {
    /// Episodes.
    pub runs: usize,
    /// Episodes that reached the goal.
    pub solved: usize,
    /// How episodes ended (`solved`, `action-limit`, `invalid-state`, ...), with counts.
    pub ends: BTreeMap<String, usize>,
    /// The median actions executed over the solved episodes.
    pub median_solved_steps: Option<f64>,
    /// Searches over all episodes.
    pub searches: usize,
    /// Plan repairs over all episodes.
    pub repairs: usize,
    /// The mean plan decrease per executed action over the episodes that report one.
    pub decrease: Option<f64>,
}

/// The closed-loop cells of `results`, in detail.
pub fn closed_details(results: &[RunResult]) -> BTreeMap<(String, String, Algorithm), ClosedCell> {
    let mut out: BTreeMap<_, ClosedCell> = BTreeMap::new();
    let mut steps: BTreeMap<(String, String, Algorithm), Vec<f64>> = BTreeMap::new();
    let mut dec: BTreeMap<(String, String, Algorithm), Vec<f64>> = BTreeMap::new();
    for r in results.iter().filter(|r| r.spec.table == "closed") {
        let key = (
            r.spec.domain.clone(),
            r.spec.variant.clone(),
            r.spec.algorithm,
        );
        let c = out.entry(key.clone()).or_default();
        c.runs += 1;
        c.solved += r.success as usize;
        *c.ends.entry(r.status.clone()).or_default() += 1;
        c.searches += r.plans;
        c.repairs += r.repairs;
        if r.success {
            steps.entry(key.clone()).or_default().push(r.steps as f64);
        }
        if let Some(d) = r.plan_decrease_per_action {
            dec.entry(key).or_default().push(d);
        }
    }
    for (k, c) in out.iter_mut() {
        if let Some(v) = steps.get_mut(k) {
            v.sort_by(f64::total_cmp);
            c.median_solved_steps = median(v);
        }
        if let Some(v) = dec.get(k) {
            c.decrease = Some(v.iter().sum::<f64>() / v.len() as f64);
        }
    }
    out
}

/// The median of sorted values (`None` when empty).
fn median(v: &[f64]) -> Option<f64> {
    match v.len() {
        0 => None,
        n if n % 2 == 1 => Some(v[n / 2]),
        n => Some((v[n / 2 - 1] + v[n / 2]) / 2.0),
    }
}

/// Closed-loop success against the execution world's mismatch: one line per (algorithm,
/// variant) over the worlds of `suites` (each a suite directory's world name and results), in
/// the order given (mildest first). Writes an SVG to `path`; returns the markdown table.
pub fn success_vs_world(
    path: &Path,
    suites: &[(String, Vec<RunResult>)],
) -> Result<String, SuiteError> {
    let worlds: Vec<&str> = suites.iter().map(|(w, _)| w.as_str()).collect();
    // (algorithm, domain variant) -> world index -> cell
    let mut lines: BTreeMap<(Algorithm, String), BTreeMap<usize, Cell>> = BTreeMap::new();
    for (i, (_, results)) in suites.iter().enumerate() {
        for r in results.iter().filter(|r| r.spec.table == "closed") {
            let c = lines
                .entry((
                    r.spec.algorithm,
                    format!("{} {}", r.spec.domain, r.spec.variant),
                ))
                .or_default()
                .entry(i)
                .or_default();
            c.runs += 1;
            c.solved += r.success as usize;
        }
    }
    let mut md = format!("| algorithm | cell | {} |\n|---|---|", worlds.join(" | "));
    md.push_str(&"---|".repeat(worlds.len()));
    md.push('\n');
    for ((a, cell), m) in &lines {
        md.push_str(&format!("| {} | {cell} |", a.name()));
        for i in 0..worlds.len() {
            md.push_str(&m.get(&i).map_or(" — |".into(), |c| {
                format!(" {:.0} ({}/{}) |", c.percent(), c.solved, c.runs)
            }));
        }
        md.push('\n');
    }
    let e = plot_err(path);
    let root = SVGBackend::new(path, (720, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let n = worlds.len().max(1);
    let labels: Vec<String> = worlds.iter().map(|w| w.to_string()).collect();
    let mut c = ChartBuilder::on(&root)
        .caption(
            "Closed-loop success vs execution-world mismatch",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.3..(n as f64 - 0.7), 0.0..100.0)
        .map_err(&e)?;
    c.configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&move |x| {
            let i = x.round();
            if (x - i).abs() < 0.01 && i >= 0.0 && (i as usize) < labels.len() {
                labels[i as usize].clone()
            } else {
                String::new()
            }
        })
        .x_desc("execution world (mildest first)")
        .y_desc("success %")
        .draw()
        .map_err(&e)?;
    let dashes = ["", "fixed", "random", "obstacles", "shelf"];
    for ((a, cell), m) in &lines {
        let pts: Vec<(f64, f64)> = m.iter().map(|(i, c)| (*i as f64, c.percent())).collect();
        let col = color(*a);
        // One shade per variant: fixed full, random lighter, obstacles lightest.
        let k = dashes.iter().position(|d| cell.ends_with(d)).unwrap_or(0);
        let shade = col.mix(1.0 - 0.22 * (k.saturating_sub(1)) as f64);
        c.draw_series(LineSeries::new(pts.clone(), shade.stroke_width(2)))
            .map_err(&e)?
            .label(format!("{} {cell}", a.name()))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], shade.stroke_width(2))
            });
        c.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, shade.filled())))
            .map_err(&e)?;
    }
    finish(c, &root, SeriesLabelPosition::LowerLeft, path)?;
    Ok(md)
}

/// Success per algorithm and edge budget on PushT obstacles (open loop, every budget).
pub fn sweep(results: &[RunResult]) -> BTreeMap<Algorithm, BTreeMap<u64, Cell>> {
    let mut out: BTreeMap<Algorithm, BTreeMap<u64, Cell>> = BTreeMap::new();
    for r in results {
        if r.spec.domain != DomainKind::Pusht.name() || r.spec.variant != "obstacles" {
            continue;
        }
        if let Some(b) = budget_of(r) {
            let c = out
                .entry(r.spec.algorithm)
                .or_default()
                .entry(b)
                .or_default();
            c.runs += 1;
            c.solved += r.success as usize;
        }
    }
    out.retain(|_, m| m.len() > 1);
    out
}

fn plot_err<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> SuiteError + '_ {
    move |e| SuiteError::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e.to_string()),
    }
}

/// Draws the legend at `pos` and writes the file.
fn finish<'a, X: Ranged, Y: Ranged>(
    mut c: ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
    root: &DrawingArea<SVGBackend<'a>, plotters::coord::Shift>,
    pos: SeriesLabelPosition,
    path: &Path,
) -> Result<bool, SuiteError> {
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(pos)
        .draw()
        .map_err(plot_err(path))?;
    root.present().map_err(plot_err(path))?;
    Ok(true)
}

fn color(a: Algorithm) -> RGBColor {
    match a {
        Algorithm::Pachs => RGBColor(214, 39, 40),
        Algorithm::Epase => RGBColor(31, 119, 180),
        Algorithm::SingleRollout => RGBColor(127, 127, 127),
        Algorithm::ParallelRollout => RGBColor(44, 160, 44),
        Algorithm::Beam => RGBColor(255, 127, 14),
    }
}

/// Success vs edge budget (log x), one line per algorithm.
fn plot_sweep(path: &Path, results: &[RunResult]) -> Result<bool, SuiteError> {
    let sweep = sweep(results);
    if sweep.is_empty() {
        return Ok(false);
    }
    let e = plot_err(path);
    let budgets: Vec<u64> = sweep.values().flat_map(|m| m.keys().copied()).collect();
    let lo = *budgets.iter().min().expect("non-empty") as f64;
    let hi = *budgets.iter().max().expect("non-empty") as f64;
    let root = SVGBackend::new(path, (640, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut c = ChartBuilder::on(&root)
        .caption(
            "PushT obstacles: success vs edge budget",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((lo * 0.8..hi * 1.25).log_scale(), 0.0..100.0)
        .map_err(&e)?;
    c.configure_mesh()
        .x_desc("edge budget")
        .y_desc("success %")
        .draw()
        .map_err(&e)?;
    for (a, m) in &sweep {
        let pts: Vec<(f64, f64)> = m.iter().map(|(b, c)| (*b as f64, c.percent())).collect();
        let col = color(*a);
        c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
            .map_err(&e)?
            .label(a.name())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
        c.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, col.filled())))
            .map_err(&e)?;
    }
    finish(c, &root, SeriesLabelPosition::UpperLeft, path)
}

/// Success per (table, domain, variant) as grouped bars, one bar per algorithm.
fn plot_bars(path: &Path, results: &[RunResult]) -> Result<bool, SuiteError> {
    let cells = cells(results);
    let groups: Vec<(String, String, String)> = {
        let mut v: Vec<_> = cells
            .keys()
            .map(|k| (k.0.clone(), k.1.clone(), k.2.clone()))
            .collect();
        v.dedup();
        v.sort_by_key(|(t, d, var)| (t != "open", rank(d, var)));
        v
    };
    if groups.is_empty() {
        return Ok(false);
    }
    let algos: Vec<Algorithm> = Algorithm::ALL
        .into_iter()
        .filter(|a| cells.keys().any(|k| k.3 == *a))
        .collect();
    let e = plot_err(path);
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let labels: Vec<String> = groups
        .iter()
        .map(|(t, d, v)| {
            // Short labels: `panda` for panda-shelf.
            let d = d.strip_suffix("-shelf").unwrap_or(d);
            format!("{d} {v} ({t})")
        })
        .collect();
    let mut c = ChartBuilder::on(&root)
        .caption("Success per variant", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..groups.len() as f64, 0.0..100.0)
        .map_err(&e)?;
    let l2 = labels.clone();
    c.configure_mesh()
        .disable_x_mesh()
        .light_line_style(WHITE)
        .x_labels(groups.len() * 2 + 1)
        .x_label_formatter(&move |x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.01 && i < l2.len() {
                l2[i].clone()
            } else {
                String::new()
            }
        })
        .y_desc("success %")
        .draw()
        .map_err(&e)?;
    let w = 0.8 / algos.len() as f64;
    for (j, a) in algos.iter().enumerate() {
        let col = color(*a);
        let bars: Vec<Rectangle<(f64, f64)>> = groups
            .iter()
            .enumerate()
            .filter_map(|(i, (t, d, v))| {
                cells
                    .get(&(t.clone(), d.clone(), v.clone(), *a))
                    .map(|cell| {
                        let x0 = i as f64 + 0.1 + j as f64 * w;
                        Rectangle::new([(x0, 0.0), (x0 + w * 0.9, cell.percent())], col.filled())
                    })
            })
            .collect();
        c.draw_series(bars)
            .map_err(&e)?
            .label(a.name())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], col.filled()));
    }
    finish(c, &root, SeriesLabelPosition::UpperRight, path)
}

/// Edges evaluated against expansions per open-loop run, PACHS against ePA*SE (log-log).
fn plot_edges(path: &Path, results: &[RunResult]) -> Result<bool, SuiteError> {
    let pts = |a: Algorithm| -> Vec<(f64, f64)> {
        results
            .iter()
            .filter(|r| r.spec.algorithm == a && budget_of(r).is_some() && r.expansions > 0)
            .map(|r| (r.expansions as f64, r.edges_evaluated.max(1) as f64))
            .collect()
    };
    let (p, q) = (pts(Algorithm::Pachs), pts(Algorithm::Epase));
    if p.is_empty() && q.is_empty() {
        return Ok(false);
    }
    let all: Vec<&(f64, f64)> = p.iter().chain(&q).collect();
    let xmax = all.iter().map(|v| v.0).fold(1.0, f64::max) * 2.0;
    let ymax = all.iter().map(|v| v.1).fold(1.0, f64::max) * 2.0;
    let e = plot_err(path);
    let root = SVGBackend::new(path, (640, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut c = ChartBuilder::on(&root)
        .caption(
            "Edges evaluated vs expansions (open loop)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((0.8..xmax).log_scale(), (0.8..ymax).log_scale())
        .map_err(&e)?;
    c.configure_mesh()
        .x_desc("expansions")
        .y_desc("edges evaluated")
        .draw()
        .map_err(&e)?;
    for (a, v) in [(Algorithm::Pachs, p), (Algorithm::Epase, q)] {
        let col = color(a);
        c.draw_series(
            v.into_iter()
                .map(|pt| Circle::new(pt, 2, col.mix(0.6).filled())),
        )
        .map_err(&e)?
        .label(a.name())
        .legend(move |(x, y)| Circle::new((x + 6, y), 4, col.filled()));
    }
    finish(c, &root, SeriesLabelPosition::UpperLeft, path)
}

/// The distribution (empirical CDF, log x) of planning time per algorithm, open loop.
fn plot_times(path: &Path, results: &[RunResult]) -> Result<bool, SuiteError> {
    let mut by: BTreeMap<Algorithm, Vec<f64>> = BTreeMap::new();
    for r in results.iter().filter(|r| r.spec.table == "open") {
        by.entry(r.spec.algorithm)
            .or_default()
            .push(r.planning_time_s.max(1e-5));
    }
    if by.is_empty() {
        return Ok(false);
    }
    let lo = by.values().flatten().copied().fold(f64::MAX, f64::min);
    let hi = by.values().flatten().copied().fold(0.0, f64::max);
    let e = plot_err(path);
    let root = SVGBackend::new(path, (640, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut c = ChartBuilder::on(&root)
        .caption("Planning time (open loop), cumulative", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((lo * 0.8..hi * 1.25).log_scale(), 0.0..1.0)
        .map_err(&e)?;
    c.configure_mesh()
        .x_desc("planning time, s")
        .y_desc("fraction of runs")
        .draw()
        .map_err(&e)?;
    for (a, mut v) in by {
        v.sort_by(f64::total_cmp);
        let n = v.len() as f64;
        let pts: Vec<(f64, f64)> = v
            .iter()
            .enumerate()
            .map(|(i, t)| (*t, (i + 1) as f64 / n))
            .collect();
        let col = color(a);
        c.draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(&e)?
            .label(a.name())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
    }
    finish(c, &root, SeriesLabelPosition::LowerRight, path)
}

/// Draws one plot into a file; `false` when the results hold nothing to draw.
type PlotFn = fn(&Path, &[RunResult]) -> Result<bool, SuiteError>;

/// Writes `report.md` and the SVG plots into `dir` (a suite or merged directory); returns the
/// files written.
pub fn write(dir: &Path) -> Result<Vec<PathBuf>, SuiteError> {
    let manifest =
        Manifest::load(dir)?.ok_or_else(|| SuiteError::NotASuiteDir(dir.display().to_string()))?;
    let (results, _, _) = read_results(dir)?;
    let mut written = Vec::new();
    let mut md = markdown(&manifest, &results);
    md.push_str("Plots: ");
    let plots: [(&str, PlotFn); 4] = [
        ("success_vs_budget.svg", plot_sweep),
        ("success_per_variant.svg", plot_bars),
        ("edges_vs_expansions.svg", plot_edges),
        ("planning_time.svg", plot_times),
    ];
    let mut names = Vec::new();
    for (name, f) in plots {
        let path = dir.join(name);
        if f(&path, &results)? {
            names.push(format!("`{name}`"));
            written.push(path);
        }
    }
    md.push_str(&names.join(", "));
    md.push('\n');
    let path = dir.join("report.md");
    std::fs::write(&path, md).map_err(|source| SuiteError::Io {
        path: path.display().to_string(),
        source,
    })?;
    written.insert(0, path);
    Ok(written)
}
