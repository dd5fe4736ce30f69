//! `pachs recipe`: every shipped model's recipe passes its dry run (each path it reads is
//! tracked in git or made by an earlier step), a recipe that reads anything else is refused
//! naming the step and the path, and `recipe run` runs steps in order, resumes, and writes
//! cards that record the git commit they were trained at.

use crate::common::Scratch;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository's root.
const ROOT: &str = crate::common::ROOT;

/// Runs the binary with `args` in `dir`.
fn pachs_in(dir: &Path, args: &[&str]) -> Output {
    crate::common::bin()
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the binary runs")
}

/// Whether the crate is a git checkout (the recipes' check asks git which files are tracked;
/// a source archive without `.git` cannot answer).
/// Where it is not and `PACHS_REQUIRE_GIT=1` (as `.ci/run` sets it, on its clone), that is a
/// failure rather than a skip.
fn in_git() -> bool {
    let yes = Command::new("git")
        .args(["-C", ROOT, "rev-parse", "--show-toplevel"])
        .output()
        .is_ok_and(|o| o.status.success());
    let required = std::env::var("PACHS_REQUIRE_GIT").is_ok_and(|v| v == "1");
    assert!(
        yes || !required,
        "PACHS_REQUIRE_GIT=1 but {ROOT} is not a git checkout (or git is missing)"
    );
    yes
}

/// The recipe files in `recipes/`.
fn recipes() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(Path::new(ROOT).join("recipes"))
        .expect("recipes/")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_recipe_passes_its_dry_run() {
    if !in_git() {
        eprintln!("skipped: {ROOT} is not a git checkout");
        return;
    }
    let files = recipes();
    assert!(files.len() >= 2, "{files:?}");
    let args: Vec<String> = std::iter::once("recipe".to_string())
        .chain(std::iter::once("check".to_string()))
        .chain(files.iter().map(|f| f.display().to_string()))
        .collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = pachs_in(Path::new(ROOT), &args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout.matches(": ok: ").count(), files.len(), "{stdout}");
    // Every shipped model is rebuilt by a recipe, which writes outside weights/.
    let mut rebuilt = Vec::new();
    for f in &files {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(f).unwrap()).unwrap();
        for (shipped, to) in r["rebuilds"].as_object().expect("rebuilds") {
            assert!(!to.as_str().unwrap().starts_with("weights/"), "{to}");
            rebuilt.push(shipped.clone());
        }
        assert!(!r["determinism"].as_str().unwrap().is_empty());
    }
    for e in std::fs::read_dir(Path::new(ROOT).join("weights")).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if name.ends_with(".safetensors") || name.ends_with(".json") {
            let path = format!("weights/{name}");
            assert!(rebuilt.contains(&path), "no recipe rebuilds {path}");
        }
    }
}

/// Writes `recipe` into `dir` and runs `pachs recipe check` on it from the repository.
fn check_scratch(dir: &Path, name: &str, recipe: serde_json::Value) -> Output {
    let file = dir.join(format!("{name}.json"));
    std::fs::write(&file, serde_json::to_string_pretty(&recipe).unwrap()).unwrap();
    pachs_in(
        Path::new(ROOT),
        &["recipe", "check", file.to_str().unwrap()],
    )
}

/// A one-step recipe whose step is `step`.
fn one_step(step: serde_json::Value) -> serde_json::Value {
    serde_json::json!({
        "format": "pachs-recipe 1",
        "model": "scratch",
        "rebuilds": {},
        "run_dir": "runs/recipe-scratch",
        "cost": "none",
        "determinism": "none",
        "steps": [step],
    })
}

/// Asserts exit status 2 and that stderr names every one of `needles`.
fn refused(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` not in: {err}");
    }
}

#[test]
fn a_recipe_reading_an_untracked_path_is_refused_naming_step_and_path() {
    if !in_git() {
        eprintln!("skipped: {ROOT} is not a git checkout");
        return;
    }
    let dir = Scratch::new("pachs-recipe", "refused");
    let untracked = "runs/recipe-scratch-untracked/never-made.safetensors";
    let out = check_scratch(
        &dir,
        "untracked",
        one_step(serde_json::json!({
            "name": "evaluate a model nobody made",
            "args": ["eval", "--domain", "toy", "--weights", untracked],
            "reads": [untracked],
        })),
    );
    refused(
        &out,
        &[
            "step 1 (`evaluate a model nobody made`)",
            untracked,
            "neither tracked in git nor written by an earlier step",
        ],
    );
    // A path the command line reads but the step does not declare.
    let out = check_scratch(
        &dir,
        "undeclared",
        one_step(serde_json::json!({
            "name": "undeclared",
            "args": ["eval", "--domain", "pusht", "--weights", "weights/pusht.safetensors"],
        })),
    );
    refused(
        &out,
        &["step 1 (`undeclared`)", "weights/pusht.safetensors"],
    );
    // Writing over the shipped models.
    let out = check_scratch(
        &dir,
        "weights",
        one_step(serde_json::json!({
            "name": "overwrite",
            "args": ["demos", "--domain", "toy", "--out", "weights/x.demos"],
            "writes": ["weights/x.demos"],
        })),
    );
    refused(
        &out,
        &[
            "step 1 (`overwrite`)",
            "weights/x.demos",
            "outside the run directory",
        ],
    );
    // A training config's warm start and demonstration files must be declared reads
    // (configs/pusht.json, stage 3's historic config, starts from runs/p7/pusht.safetensors).
    let out = check_scratch(
        &dir,
        "config",
        one_step(serde_json::json!({
            "name": "historic config",
            "args": ["train", "--domain", "pusht", "--out", "runs/recipe-scratch/p8",
                     "--name", "pusht", "--config", "configs/pusht.json"],
            "reads": ["configs/pusht.json"],
            "writes": ["runs/recipe-scratch/p8/pusht.safetensors", "runs/recipe-scratch/p8/pusht.json"],
        })),
    );
    refused(
        &out,
        &["step 1 (`historic config`)", "runs/p7/pusht.safetensors"],
    );
}

/// Removes a folder of the repository when dropped.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn recipe_run_resumes_and_its_cards_record_the_git_commit() {
    if !in_git() {
        eprintln!("skipped: {ROOT} is not a git checkout");
        return;
    }
    let run_dir = format!("runs/recipe-test-{}", std::process::id());
    let _cleanup = RemoveOnDrop(Path::new(ROOT).join(&run_dir));
    let demos = format!("{run_dir}/toy.demos");
    let model = format!("{run_dir}/m/toy");
    let recipe = serde_json::json!({
        "format": "pachs-recipe 1",
        "model": "toy",
        "rebuilds": {},
        "run_dir": run_dir,
        "cost": "seconds",
        "determinism": "one thread",
        "steps": [
            {"name": "demonstrations",
             "args": ["demos", "--domain", "toy", "--instances", "2", "--budget", "3000",
                      "--threads", "1", "--seed", "4", "--out", demos],
             "writes": [demos]},
            {"name": "train",
             "args": ["train", "--domain", "toy", "--out", format!("{run_dir}/m"), "--name", "toy",
                      "--steps", "300", "--resume"],
             "writes": [format!("{model}.safetensors"), format!("{model}.json")]},
            {"name": "card",
             "args": ["recipe", "set-card", format!("{model}.json"), "--set", "search.std_scale=2"],
             "reads": [format!("{model}.json"), format!("{model}.safetensors")],
             "writes": [format!("{model}.json")]},
        ],
    });
    let scratch = Scratch::new("pachs-recipe", "run");
    let file = scratch.join("toy.json");
    std::fs::write(&file, serde_json::to_string_pretty(&recipe).unwrap()).unwrap();
    let file = file.to_str().unwrap();
    let root = Path::new(ROOT);
    let ok = |out: &Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        )
    };
    ok(&pachs_in(root, &["recipe", "run", file, "--to-step", "1"]));
    assert!(root.join(&demos).exists());
    assert!(!root.join(format!("{model}.json")).exists());
    let out = pachs_in(root, &["recipe", "run", file]);
    ok(&out);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("resuming at step 2"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join(format!("{model}.json"))).unwrap())
            .unwrap();
    let commit = card["provenance"]["git_commit"]
        .as_str()
        .expect("git_commit");
    assert_eq!(commit.len(), 40, "{commit}");
    assert!(commit.chars().all(|c| c.is_ascii_hexdigit()));
    assert!(card["provenance"]["git_dirty"].is_boolean());
    assert_eq!(card["search"]["std_scale"], 2.0);
    assert_eq!(card["provenance"]["card_edits"][0], "search.std_scale = 2");
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root.join(&run_dir).join("recipe_state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(state["steps_done"], 3);
    // Done: nothing runs again.
    let out = pachs_in(root, &["recipe", "run", file]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("are done"));
    // A finished step edited since it ran is not skipped silently: the resume names it.
    let mut edited = recipe.clone();
    edited["steps"][0]["args"][10] = serde_json::json!("5");
    std::fs::write(file, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
    let out = pachs_in(root, &["recipe", "run", file]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("step 1 of")
            && err.contains("changed since it ran")
            && err.contains("--from-step 1"),
        "{err}"
    );
}

#[test]
fn a_card_trained_outside_git_has_no_commit() {
    let dir = Scratch::new("pachs-recipe", "nogit");
    let in_repo = Command::new("git")
        .arg("-C")
        .arg(&*dir)
        .args(["rev-parse", "HEAD"])
        .output()
        .is_ok_and(|o| o.status.success());
    if in_repo {
        eprintln!("skipped: {} is inside a git checkout", dir.display());
        return;
    }
    let out = pachs_in(
        &dir,
        &[
            "train", "--domain", "toy", "--out", "m", "--name", "toy", "--steps", "200",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("m/toy.json")).unwrap()).unwrap();
    assert!(card["provenance"].get("git_commit").is_none());
    assert!(card["provenance"].get("git_dirty").is_none());
}

#[test]
fn pusht_searches_can_run_on_the_lattice_the_shipped_models_were_distilled_on() {
    use pachs::domain::pusht::Variant;
    use pachs::train::tasks::{PushTTask, Task};
    use pachs::train::DistillConfig;
    use rand::SeedableRng;
    let old = (0.005, std::f64::consts::TAU / 120.0);
    let task = PushTTask {
        lattice: Some(old),
        ..PushTTask::new(Variant::Random)
    };
    let draw = |t: &PushTTask| t.sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
    let (on, off) = (draw(&task), draw(&PushTTask::new(Variant::Random)));
    // The same instance, on the other lattice.
    assert_eq!(on.config().goal, off.config().goal);
    assert_eq!(on.config().start, off.config().start);
    let c = on.config();
    assert_eq!((c.key_resolution, c.yaw_resolution), old);
    assert_eq!(off.config().key_resolution, 0.01);
    for d in task.test_set(2) {
        assert_eq!(d.config().key_resolution, 0.005);
    }
    // Distillation rounds on other instances keep it.
    let other = task
        .distillation_task(&DistillConfig {
            curriculum: false,
            random_share: Some(1.0),
            ..DistillConfig::default()
        })
        .expect("another task");
    assert_eq!(other.lattice, Some(old));
    // `pachs demos` takes it and says so in the file's source line.
    let dir = Scratch::new("pachs-recipe", "lattice");
    let file = dir.join("d.demos");
    let out = pachs_in(
        &dir,
        &[
            "demos",
            "--domain",
            "pusht",
            "--variant",
            "random",
            "--instances",
            "1",
            "--budget",
            "500",
            "--threads",
            "1",
            "--key-resolution",
            "0.005",
            "--yaw-resolution",
            "0.05",
            "--out",
            file.to_str().unwrap(),
            "--json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["key_resolution"], 0.005);
    let demos = pachs::train::demos::Demos::load(&file).unwrap();
    assert!(
        demos.source.contains("lattice 0.005 m / 0.05 rad"),
        "{}",
        demos.source
    );
    // Other domains have no such lattice.
    let out = pachs_in(
        &dir,
        &[
            "demos",
            "--domain",
            "toy",
            "--key-resolution",
            "0.005",
            "--out",
            "x.demos",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
}
