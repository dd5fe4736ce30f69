//! The dry run of a recipe: which files git tracks, and the checks of each step's paths.

use super::{Recipe, Step};
use serde_json::Value;
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// The `pachs` subcommands a recipe step may run.
const STEP_COMMANDS: [&str; 6] = ["demos", "train", "eval", "curves", "bench", "recipe"];

/// Top-level folders whose paths a command line may name only as declared reads or writes.
const DATA_FOLDERS: [&str; 4] = ["runs/", "weights/", "configs/", "recipes/"];

/// The git checkout recipes are relative to: its root and its tracked files.
pub struct Checkout {
    /// The repository's root (`git rev-parse --show-toplevel`).
    pub root: PathBuf,
    /// Its tracked files (`git ls-files`), relative to the root.
    tracked: HashSet<String>,
}

impl Checkout {
    /// The checkout around the current directory.
    pub fn find() -> Result<Checkout, String> {
        let top = git(Path::new("."), &["rev-parse", "--show-toplevel"]).map_err(|e| {
            format!(
                "recipes need a git checkout (their paths are relative to its root, and git \
                 says which files are tracked): {e}"
            )
        })?;
        let root = PathBuf::from(top.trim());
        let tracked = git(&root, &["ls-files", "-z"])?
            .split('\0')
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect();
        Ok(Checkout { root, tracked })
    }

    /// Whether `path` (normalised, relative to the root) is tracked.
    fn is_tracked(&self, path: &str) -> bool {
        self.tracked.contains(path)
    }
}

/// Runs `git -C dir args` and returns its stdout, or why it failed.
fn git(dir: &Path, args: &[&str]) -> Result<String, String> {
    let out = std::process::Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(args)
        .output()
        .map_err(|e| format!("git {}: {e}", args.join(" ")))?;
    if !out.status.success() {
        return Err(format!(
            "git {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// `path` as the recipe compares paths: relative to the repository's root, `/`-separated,
/// without `.` parts or a trailing `/`; refused when absolute, empty or leaving the root.
fn normal(path: &str) -> Result<String, String> {
    if path.starts_with('/') || path.contains('\\') {
        return Err(format!(
            "`{path}`: recipe paths are relative to the repository's root, with `/`"
        ));
    }
    let parts: Vec<&str> = path
        .split('/')
        .filter(|p| !p.is_empty() && *p != ".")
        .collect();
    if parts.is_empty() || parts.contains(&"..") {
        return Err(format!(
            "`{path}`: a path inside the repository, without `..`"
        ));
    }
    Ok(parts.join("/"))
}

/// Whether `path` lies inside the folder `dir` (both normalised).
fn under(path: &str, dir: &str) -> bool {
    path.strip_prefix(dir).is_some_and(|r| r.starts_with('/'))
}

/// Every value of `--flag` in `args` (as `--flag VALUE` or `--flag=VALUE`).
fn flag_values<'a>(args: &'a [String], flag: &str) -> Vec<&'a str> {
    let mut out = Vec::new();
    for (i, a) in args.iter().enumerate() {
        if a == flag {
            if let Some(v) = args.get(i + 1) {
                out.push(v.as_str());
            }
        } else if let Some(v) = a.strip_prefix(flag).and_then(|r| r.strip_prefix('=')) {
            out.push(v);
        }
    }
    out
}

/// The paths `step`'s command line reads and writes, as far as its flags say: `--config`,
/// `--weights`, `--log` and a `--proposer` file are read; `--out` is written (`train`: its
/// `NAME.safetensors` and card); `recipe set-card CARD` reads and writes the card; a training
/// config's `init` and `demos` are read (the config is read from the checkout).
fn named_paths(step: &Step, co: &Checkout) -> Result<(Vec<String>, Vec<String>), String> {
    let args = &step.args;
    let (mut reads, mut writes) = (Vec::new(), Vec::new());
    for flag in ["--config", "--weights", "--log"] {
        reads.extend(flag_values(args, flag).into_iter().map(String::from));
    }
    let proposers = flag_values(args, "--proposer");
    reads.extend(
        proposers
            .into_iter()
            .filter(|p| *p != "hand")
            .map(String::from),
    );
    let outs: Vec<String> = flag_values(args, "--out")
        .into_iter()
        .map(String::from)
        .collect();
    match args[0].as_str() {
        "train" => {
            let name = flag_values(args, "--name")
                .first()
                .copied()
                .unwrap_or("model");
            for out in &outs {
                writes.push(format!("{out}/{name}.safetensors"));
                writes.push(format!("{out}/{name}.json"));
            }
            for config in flag_values(args, "--config") {
                reads.extend(config_inputs(&co.root, config)?);
            }
        }
        "recipe" => {
            let card = args.get(2).filter(|c| !c.starts_with("--")).ok_or(
                "`recipe set-card` takes the card first: [\"recipe\", \"set-card\", CARD, \"--set\", ...]",
            )?;
            reads.push(card.clone());
            writes.push(card.clone());
        }
        "bench" => {}
        _ => writes.extend(outs),
    }
    Ok((reads, writes))
}

/// The paths a training config (`path`, relative to `root`) makes the run read: its `init`
/// and its `demos`.
fn config_inputs(root: &Path, path: &str) -> Result<Vec<String>, String> {
    let file = root.join(path);
    let text = std::fs::read_to_string(&file)
        .map_err(|e| format!("its config {path} cannot be read: {e}"))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| format!("its config {path}: {e}"))?;
    let mut out = Vec::new();
    if let Some(init) = v.get("init").and_then(Value::as_str) {
        out.push(init.to_string());
    }
    for d in v
        .get("demos")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        let d = d
            .as_str()
            .ok_or_else(|| format!("its config {path}: `demos` holds a non-string"))?;
        out.push(d.to_string());
    }
    Ok(out)
}

/// Checks one step's command line against its declared paths: the subcommand is one a recipe
/// may run, every path its flags or config name is declared, and no other argument names a
/// path under the data folders without being declared.
fn check_command(
    step: &Step,
    reads: &[String],
    writes: &[String],
    co: &Checkout,
) -> Result<(), String> {
    let Some(cmd) = step.args.first() else {
        return Err("an empty command line".into());
    };
    if !STEP_COMMANDS.contains(&cmd.as_str()) {
        return Err(format!(
            "runs `pachs {cmd}`; a step runs one of: {}",
            STEP_COMMANDS.join(", ")
        ));
    }
    if cmd == "recipe" && step.args.get(1).map(String::as_str) != Some("set-card") {
        return Err("of `pachs recipe`, a step may run `set-card` only".into());
    }
    let (named_reads, named_writes) = named_paths(step, co)?;
    for p in named_reads {
        if !reads.contains(&normal(&p)?) {
            return Err(format!(
                "its command reads {p}, which is not among the step's reads"
            ));
        }
    }
    for p in named_writes {
        if !writes.contains(&normal(&p)?) {
            return Err(format!(
                "its command writes {p}, which is not among the step's writes"
            ));
        }
    }
    for a in &step.args {
        let value = a.split_once('=').map_or(a.as_str(), |(_, v)| v);
        if DATA_FOLDERS.iter().any(|f| value.starts_with(f)) {
            let p = normal(value)?;
            let declared = |list: &[String]| list.iter().any(|d| *d == p || under(d, &p));
            if !declared(reads) && !declared(writes) {
                return Err(format!(
                    "its command names {value}, which is in neither the step's reads nor its writes"
                ));
            }
        }
    }
    Ok(())
}

/// Every path of `list`, normalised.
fn normal_all(list: &[String]) -> Result<Vec<String>, String> {
    list.iter().map(|p| normal(p)).collect()
}

/// The recipe's run directory, normalised: refused under `weights/` or holding tracked files.
fn run_dir(recipe: &Recipe, co: &Checkout) -> Result<String, String> {
    let dir = normal(&recipe.run_dir).map_err(|e| format!("run_dir {e}"))?;
    if dir == "weights" || under(&dir, "weights") {
        return Err(format!(
            "run_dir {dir} is under weights/: a recipe never writes over the shipped models"
        ));
    }
    if let Some(t) = co.tracked.iter().find(|t| under(t, &dir)) {
        return Err(format!(
            "run_dir {dir} holds the tracked file {t}: a run directory is for outputs"
        ));
    }
    Ok(dir)
}

/// The dry run: `Ok` when every read of every step is tracked in git or written by an earlier
/// step, every write lies under the run directory, the command lines name only declared
/// paths, and every rebuilt file is tracked and written; else the first problem, naming the
/// step and the path.
pub fn check(recipe: &Recipe, co: &Checkout) -> Result<(), String> {
    let dir = run_dir(recipe, co)?;
    if recipe.steps.is_empty() {
        return Err("no steps".into());
    }
    let mut written: HashSet<String> = HashSet::new();
    for (i, step) in recipe.steps.iter().enumerate() {
        let at = |m: String| format!("step {} (`{}`): {m}", i + 1, step.name);
        let reads = normal_all(&step.reads).map_err(at)?;
        let writes = normal_all(&step.writes).map_err(at)?;
        check_command(step, &reads, &writes, co).map_err(at)?;
        if let Some(r) = reads
            .iter()
            .find(|r| !co.is_tracked(r) && !written.contains(*r))
        {
            return Err(at(format!(
                "reads {r}, which is neither tracked in git nor written by an earlier step"
            )));
        }
        if let Some(w) = writes.iter().find(|w| !under(w, &dir)) {
            return Err(at(format!("writes {w}, outside the run directory {dir}")));
        }
        written.extend(writes);
    }
    for (shipped, rebuilt) in &recipe.rebuilds {
        if !co.is_tracked(&normal(shipped)?) {
            return Err(format!("rebuilds {shipped}, which is not tracked in git"));
        }
        if !written.contains(&normal(rebuilt)?) {
            return Err(format!(
                "rebuilds {shipped} as {rebuilt}, which no step writes"
            ));
        }
    }
    Ok(())
}
