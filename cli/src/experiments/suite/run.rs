//! Running a shard of a suite into its directory, resuming what is already there.

use super::execute::{execute, Instances, Models, RunContext};
use super::manifest::Manifest;
use super::results::{read_results, RunResult};
use super::spec::{RunSpec, Shard};
use super::{io_err, write_atomic, Suite, SuiteError};
use pachs::models;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::Path;

/// What [`run`] did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// Runs in the shard.
    pub runs: usize,
    /// Already in the directory (skipped).
    pub skipped: usize,
    /// Run now.
    pub ran: usize,
    /// A half-written line was found and cut off (its run redone).
    pub repaired_half_line: bool,
}

/// Runs `shard` of `suite` into `dir` (created if needed), skipping the runs already there;
/// `progress` is called after each run with (done, total).
pub fn run(
    suite: &Suite,
    shard: Shard,
    dir: &Path,
    ctx: &RunContext,
    mut progress: impl FnMut(usize, usize, &RunResult),
) -> Result<RunSummary, SuiteError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let manifest = Manifest::of(suite, Some(shard), ctx);
    match Manifest::load(dir)? {
        Some(m) if m != manifest => {
            return Err(SuiteError::OtherSuite {
                dir: dir.display().to_string(),
                found: m.describe(),
                expected: manifest.describe(),
            })
        }
        Some(_) => {}
        None => {
            if dir.join("results.jsonl").exists() {
                return Err(SuiteError::OtherSuite {
                    dir: dir.display().to_string(),
                    found: "results without a manifest".into(),
                    expected: manifest.describe(),
                });
            }
            let path = dir.join("manifest.json");
            let text = serde_json::to_string_pretty(&manifest).expect("manifest");
            write_atomic(&path, text.as_bytes())?;
        }
    }
    let runs = suite.shard(shard);
    let wanted: HashSet<String> = runs.iter().map(|r| r.id()).collect();
    let (done, complete_len, partial) = read_results(dir)?;
    let path = dir.join("results.jsonl");
    let mut have = HashSet::new();
    for (k, r) in done.iter().enumerate() {
        if !wanted.contains(&r.id) || r.suite != suite.name {
            return Err(SuiteError::Malformed {
                file: path.display().to_string(),
                line: k + 1,
                reason: format!(
                    "run `{}` is not in shard {shard} of suite `{}`",
                    r.id, suite.name
                ),
            });
        }
        have.insert(r.id.clone());
    }
    if partial {
        // A run killed mid-write: cut its half line off (it is redone below).
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(io_err(&path))?;
        f.set_len(complete_len).map_err(io_err(&path))?;
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(io_err(&path))?;
    let todo: Vec<&RunSpec> = runs
        .iter()
        .copied()
        .filter(|r| !have.contains(&r.id()))
        .collect();
    let machine = models::machine_description();
    let mut models = Models {
        ctx: ctx.clone(),
        loaded: HashMap::new(),
    };
    let mut instances = Instances::default();
    let total = runs.len();
    let mut finished = have.len();
    for spec in &todo {
        let r = execute(
            &suite.name,
            spec,
            &mut models,
            &mut instances,
            suite.instances,
            &machine,
        )?;
        let mut line = serde_json::to_string(&r).expect("result");
        line.push('\n');
        file.write_all(line.as_bytes()).map_err(io_err(&path))?;
        file.flush().map_err(io_err(&path))?;
        finished += 1;
        progress(finished, total, &r);
    }
    Ok(RunSummary {
        runs: total,
        skipped: have.len(),
        ran: todo.len(),
        repaired_half_line: partial,
    })
}
