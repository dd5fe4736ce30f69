//! `pachs recipe run`: the steps as subprocesses, in order, with the state that resumes them.

use super::{check, load, shell_line, Checkout, RunArgs, Step};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::path::Path;

/// How far `pachs recipe run` got in a run directory (`recipe_state.json`).
#[derive(Debug, Default, Serialize, Deserialize)]
struct RunState {
    /// The recipe's model (a state of another recipe is refused).
    model: String,
    /// Steps 1 to this one finished.
    steps_done: usize,
    /// One entry per finished step: number, name, wall time and the step's digest
    /// ([`step_digest`]), which a resume compares with the recipe as it is now.
    log: Vec<Value>,
}

/// A digest of what a step runs (its command line, reads and writes; FNV-1a, stable across
/// builds): a finished step whose recipe entry has changed since is not skipped on resume.
fn step_digest(step: &Step) -> String {
    let mut h = pachs::util::Fnv1a::new();
    for part in [&step.args, &step.reads, &step.writes] {
        for s in part.iter().map(String::as_str).chain(["\u{1f}"]) {
            h.write(s.as_bytes()).write(&[0]);
        }
    }
    format!("{:016x}", h.finish())
}

impl RunState {
    /// The first finished step whose recipe entry differs from the one that ran (by
    /// [`step_digest`]; entries from before digests were recorded are taken as they are).
    fn changed_step(&self, steps: &[Step]) -> Option<usize> {
        // The last run of each step counts (`--from-step` runs steps again).
        let ran: std::collections::BTreeMap<usize, &str> = self
            .log
            .iter()
            .filter_map(|e| Some((e["step"].as_u64()? as usize, e["digest"].as_str()?)))
            .collect();
        ran.into_iter().find_map(|(i, digest)| {
            let now = steps.get(i.checked_sub(1)?).map(step_digest);
            (now.as_deref() != Some(digest)).then_some(i)
        })
    }
}

impl RunState {
    /// The state in `path`, or a fresh one for `model` when there is none.
    fn load(path: &Path, model: &str) -> Result<RunState, String> {
        if !path.exists() {
            return Ok(RunState {
                model: model.into(),
                ..RunState::default()
            });
        }
        let s: RunState = crate::cmd::read_json(path, "recipe run state")?;
        if s.model != model {
            return Err(format!(
                "{} is the state of the recipe of `{}`, not `{model}`",
                path.display(),
                s.model
            ));
        }
        Ok(s)
    }

    /// Writes the state.
    fn save(&self, path: &Path) -> Result<(), String> {
        let text = serde_json::to_string_pretty(self).expect("state serialises");
        std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// `pachs recipe run`: the dry run first, then the steps from `--from-step` (else after the
/// last finished one) to the end, the state saved after each.
pub(super) fn run_cmd(a: &RunArgs) -> Result<(), String> {
    let co = Checkout::find()?;
    let recipe = load(&a.file)?;
    check(&recipe, &co).map_err(|e| format!("{}: {e}", a.file.display()))?;
    let dir = co.root.join(&recipe.run_dir);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let state_path = dir.join("recipe_state.json");
    let mut state = RunState::load(&state_path, &recipe.model)?;
    if a.from_step.is_none() {
        if let Some(k) = state.changed_step(&recipe.steps) {
            return Err(format!(
                "step {k} of {} changed since it ran (its command, reads or writes): run it \
                 again with `--from-step {k}`",
                a.file.display()
            ));
        }
    }
    let n = recipe.steps.len();
    let last = match a.to_step {
        Some(s) if s == 0 || s > n => {
            return Err(format!("--to-step {s}: the recipe has steps 1 to {n}"))
        }
        Some(s) => s,
        None => n,
    };
    let first = match a.from_step {
        Some(s) if s == 0 || s > n => {
            return Err(format!("--from-step {s}: the recipe has steps 1 to {n}"))
        }
        Some(s) => s,
        None => state.steps_done + 1,
    };
    if first > last {
        println!(
            "steps 1 to {} of {} are done ({}); --from-step N runs them again from N",
            state.steps_done,
            a.file.display(),
            state_path.display()
        );
        return Ok(());
    }
    if a.from_step.is_none() && state.steps_done > 0 {
        eprintln!(
            "resuming at step {first} of {n} ({} done)",
            match state.steps_done {
                1 => "step 1 is".to_string(),
                k => format!("steps 1 to {k} are"),
            }
        );
    }
    let exe = std::env::current_exe().map_err(|e| format!("this binary's path: {e}"))?;
    for i in first..=last {
        let wall_s = run_step(&exe, &co.root, &recipe.steps[i - 1], i, n, &a.file)?;
        state.steps_done = i;
        state.log.push(
            json!({"step": i, "name": recipe.steps[i - 1].name, "wall_s": wall_s,
                         "digest": step_digest(&recipe.steps[i - 1])}),
        );
        state.save(&state_path)?;
    }
    for (shipped, rebuilt) in &recipe.rebuilds {
        if co.root.join(rebuilt).exists() {
            println!("{shipped} rebuilt as {rebuilt}");
        }
    }
    Ok(())
}

/// Runs step `i` of `n` as a subprocess `exe` in `root` (its reads must exist; the folders of
/// its writes are made first); returns its wall time in seconds.
fn run_step(
    exe: &Path,
    root: &Path,
    step: &Step,
    i: usize,
    n: usize,
    file: &Path,
) -> Result<f64, String> {
    let at = |m: String| format!("step {i} (`{}`): {m}", step.name);
    for r in &step.reads {
        if !root.join(r).exists() {
            return Err(at(format!("reads {r}, which does not exist")));
        }
    }
    for w in &step.writes {
        if let Some(parent) = root.join(w).parent() {
            std::fs::create_dir_all(parent)
                .map_err(|e| at(format!("{}: {e}", parent.display())))?;
        }
    }
    eprintln!(
        "[{i}/{n}] {}\n        {}",
        step.name,
        shell_line(&step.args)
    );
    let t0 = std::time::Instant::now();
    let status = std::process::Command::new(exe)
        .args(&step.args)
        .current_dir(root)
        .status()
        .map_err(|e| at(format!("{}: {e}", exe.display())))?;
    if !status.success() {
        return Err(at(format!(
            "failed ({status}); once fixed, go on with `pachs recipe run {} --from-step {i}`",
            file.display()
        )));
    }
    Ok(t0.elapsed().as_secs_f64())
}
