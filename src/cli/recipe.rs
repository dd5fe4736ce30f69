//! `pachs recipe`: rebuild a shipped model from the repository alone.
//!
//! A recipe (`recipes/*.json`, [`Recipe`]) is an ordered list of `pachs` command lines, each
//! with the paths it reads and writes, all relative to the repository's root.
//! `pachs recipe check` is the dry run: every path a step reads must be tracked in git or
//! written by an earlier step of the same recipe, every path it writes must lie under the
//! recipe's run directory (never `weights/`), and the paths its command line names (flags'
//! paths, a training config's `demos` and `init`) must be among its declared reads and writes,
//! so that the declarations cannot leave an input out. `pachs recipe run` runs the steps in
//! order as subprocesses of this binary, in the repository's root, and records after each one
//! how far it got (`RUN_DIR/recipe_state.json`), so an interrupted run goes on where it
//! stopped. `pachs recipe set-card` edits a model card (search settings chosen after training,
//! an ensemble's members): the one thing the shipped models' history did by hand.

use crate::policy::weights::ModelCard;
use clap::{Args, Subcommand};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

/// The `format` line of a recipe this build reads.
pub const FORMAT: &str = "pachs-recipe 1";

/// The `pachs` subcommands a recipe step may run.
const STEP_COMMANDS: [&str; 6] = ["demos", "train", "eval", "curves", "bench", "recipe"];

/// Top-level folders whose paths a command line may name only as declared reads or writes.
const DATA_FOLDERS: [&str; 4] = ["runs/", "weights/", "configs/", "recipes/"];

/// `pachs recipe ...`.
#[derive(Subcommand, Debug)]
pub enum RecipeCommand {
    /// Dry run: parse each recipe, check that every path a step reads is tracked in git or
    /// written by an earlier step and that every write lies under the recipe's run directory,
    /// and print the step list; exit 2 naming the step and the path otherwise.
    Check(CheckArgs),
    /// Run a recipe's steps in order (subprocesses of this binary, in the repository's root);
    /// resumable: without --from-step it starts after the last step that finished.
    Run(RunArgs),
    /// Set fields of a model card (`search.std_scale=10`, `search.ensemble=["a.safetensors"]`):
    /// the card must still load, with its ensemble's members, afterwards.
    SetCard(SetCardArgs),
}

/// Flags of `pachs recipe check`.
#[derive(Args, Debug)]
pub struct CheckArgs {
    /// Recipe files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

/// Flags of `pachs recipe run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// The recipe file.
    pub file: PathBuf,
    /// Run from this step (1-based) on, whatever the run directory's state says.
    #[arg(long)]
    pub from_step: Option<usize>,
    /// Stop after this step (default: the last).
    #[arg(long)]
    pub to_step: Option<usize>,
}

/// Flags of `pachs recipe set-card`.
#[derive(Args, Debug)]
pub struct SetCardArgs {
    /// The model card (`NAME.json`, or its `NAME.safetensors`).
    pub card: PathBuf,
    /// `KEY=VALUE`: a dotted key into the card and a JSON value (text that is not JSON is a
    /// string).
    #[arg(long = "set", required = true, value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// A recipe file (`recipes/*.json`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// [`FORMAT`].
    pub format: String,
    /// The model it rebuilds.
    pub model: String,
    /// The shipped files it rebuilds, each with the path the recipe writes it to.
    pub rebuilds: BTreeMap<String, String>,
    /// The folder every step writes under (never `weights/`).
    pub run_dir: String,
    /// What a run costs.
    pub cost: String,
    /// What is and is not repeatable bit for bit.
    pub determinism: String,
    /// How the rebuilt model relates to the shipped one (what could not be recovered).
    #[serde(default)]
    pub notes: Vec<String>,
    /// The steps, in order.
    pub steps: Vec<Step>,
}

/// One step of a recipe: a `pachs` command line and the paths it reads and writes.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// A short name.
    pub name: String,
    /// The command line without the program name (`["demos", "--domain", ...]`).
    pub args: Vec<String>,
    /// Paths it reads: each tracked in git or written by an earlier step.
    #[serde(default)]
    pub reads: Vec<String>,
    /// Paths it writes: each under the run directory.
    #[serde(default)]
    pub writes: Vec<String>,
    /// The historic step it reconstructs and what that made (free-form).
    #[serde(default)]
    pub note: Option<String>,
}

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

/// Reads and parses a recipe file (its steps are checked by [`check`]).
pub fn load(path: &Path) -> Result<Recipe, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let recipe: Recipe =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if recipe.format != FORMAT {
        return Err(format!(
            "{}: format `{}`, this build reads `{FORMAT}`",
            path.display(),
            recipe.format
        ));
    }
    Ok(recipe)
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
    reads.extend(proposers.into_iter().filter(|p| *p != "hand").map(String::from));
    let outs: Vec<String> = flag_values(args, "--out").into_iter().map(String::from).collect();
    match args[0].as_str() {
        "train" => {
            let name = flag_values(args, "--name").first().copied().unwrap_or("model");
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
    for d in v.get("demos").and_then(Value::as_array).into_iter().flatten() {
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
fn check_command(step: &Step, reads: &[String], writes: &[String], co: &Checkout) -> Result<(), String> {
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
            return Err(at(format!(
                "writes {w}, outside the run directory {dir}"
            )));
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

/// A command line as a shell would take it back (arguments with spaces or quotes quoted).
fn shell_line(args: &[String]) -> String {
    let quote = |a: &String| {
        if a.is_empty() || a.contains(|c: char| c.is_whitespace() || "'\"$\\[]{}*?;&|<>".contains(c))
        {
            format!("'{}'", a.replace('\'', r"'\''"))
        } else {
            a.clone()
        }
    };
    std::iter::once("pachs".to_string())
        .chain(args.iter().map(quote))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Prints a checked recipe's summary and step list.
fn print_steps(file: &Path, recipe: &Recipe) {
    let rebuilt: Vec<&str> = recipe.rebuilds.keys().map(String::as_str).collect();
    println!(
        "{}: ok: `{}` rebuilds {} in {} steps under {} ({})",
        file.display(),
        recipe.model,
        rebuilt.join(", "),
        recipe.steps.len(),
        recipe.run_dir,
        recipe.cost
    );
    for (i, s) in recipe.steps.iter().enumerate() {
        println!("  {:>2}. {}", i + 1, s.name);
        println!("      {}", shell_line(&s.args));
    }
}

/// Runs `pachs recipe`.
pub fn recipe_cmd(c: &RecipeCommand) -> Result<(), String> {
    match c {
        RecipeCommand::Check(a) => check_cmd(a),
        RecipeCommand::Run(a) => run_cmd(a),
        RecipeCommand::SetCard(a) => set_card_cmd(a),
    }
}

/// `pachs recipe check`: every file checked, the passing ones listed, the failures together.
fn check_cmd(a: &CheckArgs) -> Result<(), String> {
    let co = Checkout::find()?;
    let mut failures = Vec::new();
    for file in &a.files {
        match load(file).and_then(|r| check(&r, &co).map(|()| r).map_err(|e| format!("{}: {e}", file.display()))) {
            Ok(r) => print_steps(file, &r),
            Err(e) => failures.push(e),
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(failures.join("\nerror: "))
    }
}

/// How far `pachs recipe run` got in a run directory (`recipe_state.json`).
#[derive(Debug, Default, Serialize, Deserialize)]
struct RunState {
    /// The recipe's model (a state of another recipe is refused).
    model: String,
    /// Steps 1 to this one finished.
    steps_done: usize,
    /// One entry per finished step: number, name, wall time.
    log: Vec<Value>,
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
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let s: RunState =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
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
fn run_cmd(a: &RunArgs) -> Result<(), String> {
    let co = Checkout::find()?;
    let recipe = load(&a.file)?;
    check(&recipe, &co).map_err(|e| format!("{}: {e}", a.file.display()))?;
    let dir = co.root.join(&recipe.run_dir);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let state_path = dir.join("recipe_state.json");
    let mut state = RunState::load(&state_path, &recipe.model)?;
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
        eprintln!("resuming at step {first} of {n} (steps 1 to {} are done)", state.steps_done);
    }
    let exe = std::env::current_exe().map_err(|e| format!("this binary's path: {e}"))?;
    for i in first..=last {
        let wall_s = run_step(&exe, &co.root, &recipe.steps[i - 1], i, n, &a.file)?;
        state.steps_done = i;
        state.log.push(json!({"step": i, "name": recipe.steps[i - 1].name, "wall_s": wall_s}));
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
fn run_step(exe: &Path, root: &Path, step: &Step, i: usize, n: usize, file: &Path) -> Result<f64, String> {
    let at = |m: String| format!("step {i} (`{}`): {m}", step.name);
    for r in &step.reads {
        if !root.join(r).exists() {
            return Err(at(format!("reads {r}, which does not exist")));
        }
    }
    for w in &step.writes {
        if let Some(parent) = root.join(w).parent() {
            std::fs::create_dir_all(parent).map_err(|e| at(format!("{}: {e}", parent.display())))?;
        }
    }
    eprintln!("[{i}/{n}] {}\n        {}", step.name, shell_line(&step.args));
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

/// Sets `key` (dotted: `search.std_scale`) in `v` to `value`, making the objects on the way.
fn set_path(v: &mut Value, key: &str, value: Value) -> Result<(), String> {
    let mut at = v;
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("--set {key}: an empty part in the key"));
    }
    for p in &parts[..parts.len() - 1] {
        let obj = at
            .as_object_mut()
            .ok_or_else(|| format!("--set {key}: `{p}` is inside a value that is not an object"))?;
        at = obj.entry(p.to_string()).or_insert_with(|| json!({}));
    }
    let obj = at
        .as_object_mut()
        .ok_or_else(|| format!("--set {key}: its parent is not an object"))?;
    obj.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// `pachs recipe set-card`: the fields set, the edits listed in the card's
/// `provenance.card_edits`, the card checked and written; the model (with its ensemble) must
/// then load as the commands load it, else the old card is put back.
fn set_card_cmd(a: &SetCardArgs) -> Result<(), String> {
    let path = if a.card.extension().is_some_and(|e| e == "safetensors") {
        ModelCard::path_for(&a.card)
    } else {
        a.card.clone()
    };
    let old = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut v: Value = serde_json::from_str(&old).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut edits = Vec::new();
    for s in &a.sets {
        let (key, raw) = s
            .split_once('=')
            .ok_or_else(|| format!("--set {s}: expected KEY=VALUE"))?;
        let value = serde_json::from_str(raw).unwrap_or_else(|_| Value::String(raw.into()));
        edits.push(json!(format!("{key} = {value}")));
        set_path(&mut v, key, value)?;
    }
    let mut card: ModelCard =
        serde_json::from_value(v).map_err(|e| format!("{}: {e}", path.display()))?;
    card.check().map_err(|e| e.to_string())?;
    if let Some(s) = &card.search {
        s.check().map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let log = card
        .provenance
        .entry("card_edits".into())
        .or_insert_with(|| json!([]));
    match log.as_array_mut() {
        Some(list) => list.extend(edits),
        None => return Err(format!("{}: provenance.card_edits is not a list", path.display())),
    }
    card.save(&path).map_err(|e| e.to_string())?;
    let weights = path.with_extension("safetensors");
    if let Err(e) = crate::models::check_model_for(&weights, &card.domain) {
        std::fs::write(&path, old).map_err(|e| format!("{}: {e}", path.display()))?;
        return Err(format!("{e} (the card is left as it was)"));
    }
    println!("{}: set {}", path.display(), a.sets.join(", "));
    Ok(())
}
