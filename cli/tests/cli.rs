//! The `pachs` command line, run as a user would.

use crate::common::{json_ok, pachs};
use std::process::Command;

/// The shipped PushT model (its card lists the ensemble).
const SHIPPED_PUSHT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/pusht.safetensors");

#[test]
fn plan_json_has_the_documented_fields_and_a_replayable_plan() {
    for algo in [
        "pachs",
        "epase",
        "single-rollout",
        "parallel-rollout",
        "beam",
    ] {
        let out = pachs(&[
            "plan",
            "--domain",
            "toy",
            "--algo",
            algo,
            "--instance",
            "easy:2",
            "--threads",
            "2",
            "--budget-edges",
            "20000",
            "--time-limit",
            "30",
            "--seed",
            "3",
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{algo}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
        for key in [
            "status",
            "solved",
            "cost",
            "steps",
            "planning_time_s",
            "expansions",
            "edges_evaluated",
            "threads",
            "start",
            "goal",
            "plan",
        ] {
            assert!(v.get(key).is_some(), "{algo}: missing `{key}`");
        }
        assert_eq!(v["status"], "solved", "{algo}");
        assert_eq!(v["solved"], true);
        // The open-list searches give the value each edge was ranked by; the others none.
        let ranked = v["plan"]["heuristic"].as_array().expect("plan.heuristic");
        let edges = v["plan"]["actions"].as_array().unwrap().len();
        match algo {
            "pachs" | "epase" => assert_eq!(ranked.len(), edges, "{algo}"),
            _ => assert!(ranked.is_empty(), "{algo}"),
        }
        let states = v["plan"]["states"].as_array().unwrap();
        let actions = v["plan"]["actions"].as_array().unwrap();
        assert_eq!(states.len(), actions.len() + 1);
        assert_eq!(v["steps"].as_u64().unwrap() as usize, actions.len());
        assert_eq!(states[0], v["start"]);
        // The path's length equals the reported cost (toy cost = path length).
        let pts: Vec<(f64, f64)> = states
            .iter()
            .map(|s| (s[0].as_f64().unwrap(), s[1].as_f64().unwrap()))
            .collect();
        let len: f64 = pts
            .windows(2)
            .map(|w| ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt())
            .sum();
        assert!((len - v["cost"].as_f64().unwrap()).abs() < 1e-6, "{algo}");
        // The last state is inside the goal disc.
        let (g, r) = (
            &v["goal"]["target"],
            v["goal"]["tolerance"].as_f64().unwrap(),
        );
        let last = pts.last().unwrap();
        assert!(
            ((last.0 - g[0].as_f64().unwrap()).powi(2) + (last.1 - g[1].as_f64().unwrap()).powi(2))
                .sqrt()
                <= r + 1e-9
        );
    }
}

#[test]
fn plan_without_json_prints_a_summary() {
    let out = pachs(&["plan", "--instance", "wall", "--threads", "1"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("pachs on toy: solved"), "{text}");
}

/// `cargo tree --locked --offline --prefix none` of the workspace with `args`, as text.
fn cargo_tree(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO"))
        .args(["tree", "--locked", "--offline", "--prefix", "none"])
        .args(args)
        .current_dir(crate::common::ROOT)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A controller that embeds the library with `default-features = false` builds none of the
/// application's crates: no command line (clap), progress bars (indicatif), plots (plotters)
/// or HTTP service (axum, tokio, ureq) in its dependency tree.
#[test]
fn the_library_without_default_features_has_no_application_crates() {
    let tree = |features: &[&str]| cargo_tree(&[&["-e", "normal"], features].concat());
    let crates = |t: &str| -> Vec<String> {
        t.lines()
            .filter_map(|l| l.split_whitespace().next().map(str::to_string))
            .collect()
    };
    let app = [
        "clap",
        "indicatif",
        "plotters",
        "axum",
        "tokio",
        "ureq",
        "mimalloc",
    ];
    let lean = crates(&tree(&["-p", "pachs", "--no-default-features"]));
    assert!(
        lean.iter().any(|c| c == "burn"),
        "the tree was read: {lean:?}"
    );
    for c in app {
        assert!(
            !lean.iter().any(|l| l == c),
            "{c} in the lean library's tree"
        );
    }
    // The command line's crate has them (so the check above reads the names right).
    let full = crates(&tree(&["-p", "pachs-cli"]));
    for c in app {
        assert!(
            full.iter().any(|l| l == c),
            "{c} missing from the default tree"
        );
    }
}

/// The Python wheel's build (`maturin build`, `-p pachs-python`) and the Rust test build
/// (`cargo test --features wgpu`) ask for the same features of every crate they share but
/// `pachs` itself, so in one target dir the wheel reuses the tests' compiled dependencies
/// (python/Cargo.toml's alignment entries): a lock update or a new dependency that parts them
/// fails here, not as twenty more minutes of CI.
#[test]
fn the_wheel_and_the_test_build_share_their_dependencies_features() {
    use std::collections::{BTreeMap, BTreeSet};
    let features = |args: &[&str]| -> BTreeMap<String, BTreeSet<String>> {
        let text = cargo_tree(&[&["--format", "{p} [{f}]"], args].concat());
        let mut m: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for line in text.lines() {
            let (Some(open), Some(close)) = (line.rfind('['), line.rfind(']')) else {
                continue;
            };
            let mut words = line.split_whitespace();
            let (Some(name), Some(version)) = (words.next(), words.next()) else {
                continue;
            };
            m.entry(format!("{name} {version}")).or_default().extend(
                line[open + 1..close]
                    .split(',')
                    .filter(|f| !f.is_empty())
                    .map(str::to_string),
            );
        }
        m
    };
    let tests = features(&["--features", "wgpu", "-e", "normal,build,dev"]);
    let wheel = features(&["-p", "pachs-python", "-e", "normal,build"]);
    assert!(
        wheel.contains_key("burn v0.22.1") && wheel.contains_key("pyo3 v0.30.1"),
        "the wheel's tree was read: {:?}",
        wheel.keys().take(5).collect::<Vec<_>>()
    );
    let parted: Vec<String> = wheel
        .iter()
        .filter(|(p, _)| !p.starts_with("pachs "))
        .filter_map(|(p, f)| {
            let t = tests.get(p)?;
            (t != f).then(|| {
                format!(
                    "{p}: tests only {:?}, wheel only {:?}",
                    t.difference(f).collect::<Vec<_>>(),
                    f.difference(t).collect::<Vec<_>>()
                )
            })
        })
        .collect();
    let shared = wheel.keys().filter(|p| tests.contains_key(*p)).count();
    assert!(shared > 200, "{shared} crates shared");
    assert!(parted.is_empty(), "features parted: {parted:#?}");
}

/// With no budget flag, every algorithm returns on its own: on the toy `wall` instance,
/// which no rollout of the hand proposer solves, parallel rollout (which restarts until its
/// budget ends) stops at the default edge budget.
#[test]
fn every_algorithm_returns_with_default_flags() {
    for algo in pachs::search::Algorithm::ALL.map(|a| a.name()) {
        let mut child = crate::common::bin()
            .args(["plan", "--instance", "wall", "--algo", algo, "--json"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("the binary runs");
        let t0 = std::time::Instant::now();
        while child.try_wait().unwrap().is_none() {
            if t0.elapsed() > std::time::Duration::from_secs(300) {
                child.kill().unwrap();
                panic!("{algo}: `pachs plan` with default flags ran past 300 s");
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let v = json_ok(&child.wait_with_output().unwrap());
        let edges = v["edges_evaluated"].as_u64().unwrap();
        assert!(edges <= 100_000 + 1_000, "{algo}: {edges} edges");
        if algo == "parallel-rollout" {
            assert_eq!(
                v["solved"], false,
                "the instance is one rollouts do not solve"
            );
            assert_eq!(v["status"], "budget_exhausted", "{algo}");
            assert!(edges >= 100_000, "{algo} stopped early: {edges} edges");
        }
    }
}

#[test]
fn budgets_show_in_the_status() {
    let out = pachs(&[
        "plan",
        "--instance",
        "enclosed",
        "--budget-edges",
        "50",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"], "budget_exhausted");
    assert_eq!(v["solved"], false);
    assert_eq!(v["edges_evaluated"], 50);
    let out = pachs(&[
        "plan",
        "--instance",
        "enclosed",
        "--time-limit",
        "0",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"], "timed_out");
}

/// `bench async` on the shipped PushT model: one row per (latency, threads, in-flight) cell,
/// each with its own searches, a ratio per cell with added latency, and the model loaded once
/// per latency (each load says its backend in one line), not once per cell.
#[test]
fn bench_async_reports_every_cell_on_a_model_domain() {
    let out = crate::common::bin()
        .env("PACHS_BACKEND", "auto")
        .args([
            "bench",
            "async",
            "--domain",
            "pusht",
            "--instances",
            "2",
            "--budget",
            "300",
            "--threads",
            "1,2",
            "--in-flight",
            "0,2",
            "--latency-us",
            "0,100",
            "--json",
        ])
        .output()
        .expect("the binary runs");
    let v = json_ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    // One decision line per load ("auto ->"; a refused fused kernel adds an "auto: not fused"
    // line before it on a hardware adapter).
    assert_eq!(err.matches("pachs: backend auto ->").count(), 2, "{err}");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 8);
    for r in rows {
        assert_eq!(r["instances"], 2, "{r}");
        assert!(r["edges_per_s"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["mean_batch"].as_f64().unwrap() >= 1.0, "{r}");
    }
    // Every cell appears once.
    let mut cells: Vec<_> = rows
        .iter()
        .map(|r| {
            (
                r["latency_us"].clone(),
                r["threads"].clone(),
                r["in_flight"].clone(),
            )
        })
        .map(|c| format!("{c:?}"))
        .collect();
    cells.sort();
    cells.dedup();
    assert_eq!(cells.len(), 8);
    assert_eq!(v["ratios"].as_array().unwrap().len(), 4);
    assert!(
        v["weights"]
            .as_str()
            .is_some_and(|w| w.ends_with("weights/pusht.safetensors")),
        "the report names the model it measured: {}",
        v["weights"]
    );
    let out = pachs(&["bench", "async", "--domain", "mars", "--instances", "1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown domain"));
}

#[test]
fn bad_input_is_a_clear_error_with_exit_code_2() {
    let cases: &[(&[&str], &str)] = &[
        (&["plan", "--threads", "0"], "threads"),
        (&["plan", "--k", "0"], "`k`"),
        (&["plan", "--w", "NaN"], "`w`"),
        (&["plan", "--w", "-1"], "`w`"),
        (&["plan", "--domain", "mars"], "unknown domain"),
        (&["plan", "--instance", "cluttered:x"], "bad seed"),
        (&["plan", "--time-limit", "-3"], "time-limit"),
        (
            &["plan", "--config", "/nonexistent/toy.json"],
            "cannot read",
        ),
        (
            &[
                "plan",
                "--config",
                "/nonexistent/toy.json",
                "--instance",
                "wall",
            ],
            "--config is the whole problem",
        ),
        (
            &[
                "plan",
                "--domain",
                "pusht",
                "--config",
                "/nonexistent/pusht.json",
                "--instance-seed",
                "3",
            ],
            "--config is the whole problem",
        ),
        (
            &[
                "plan",
                "--domain",
                "panda-shelf",
                "--config",
                "/nonexistent/x.json",
            ],
            "panda-shelf takes --scene",
        ),
        (
            &[
                "plan",
                "--domain",
                "pusht",
                "--instance",
                "3",
                "--instance-seed",
                "3",
            ],
            "give either `--instance` or `--instance-seed`, not both",
        ),
        // The clash, not the index that does not parse.
        (
            &[
                "plan",
                "--domain",
                "pusht",
                "--instance",
                "abc",
                "--instance-seed",
                "3",
            ],
            "give either `--instance` or `--instance-seed`, not both",
        ),
        // Refused before the model is loaded: the field clash, not the missing file.
        (
            &[
                "plan",
                "--domain",
                "pusht",
                "--weights",
                "/nonexistent/pusht.safetensors",
                "--instance",
                "3",
                "--instance-seed",
                "3",
            ],
            "give either `--instance` or `--instance-seed`, not both",
        ),
        (
            &[
                "plan",
                "--domain",
                "toy",
                "--weights",
                "/nonexistent/toy.safetensors",
                "--variant",
                "random",
            ],
            "`--variant` applies to pusht requests, not toy",
        ),
        (
            &[
                "bench",
                "trained",
                "--domain",
                "panda-shelf",
                "--instances",
                "1",
                "--std-scale",
                "0",
            ],
            "std scale",
        ),
        (
            &[
                "plan",
                "--domain",
                "panda-shelf",
                "--weights",
                "weights/panda_shelf.safetensors",
                "--std-scale",
                "-1",
            ],
            "std scale",
        ),
    ];
    for (args, needle) in cases {
        let out = pachs(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    let out = pachs(&["plan", "--algo", "astar"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown algorithm"));
}

#[test]
fn a_toy_config_file_is_read_and_validated() {
    let dir = crate::common::Scratch::new("pachs-cli", "toy-config");
    let good = dir.join("good.json");
    std::fs::write(
        &good,
        r#"{"start": [1, 5], "goal": [9, 5], "obstacles": [{"x": 5, "y": 5, "r": 1.5}]}"#,
    )
    .unwrap();
    let out = pachs(&["plan", "--config", good.to_str().unwrap(), "--json"]);
    let v = json_ok(&out);
    assert_eq!(v["solved"], true);
    let malformed = dir.join("bad.json");
    std::fs::write(&malformed, r#"{"start": [1, 5"#).unwrap();
    let out = pachs(&["plan", "--config", malformed.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("malformed toy config"));
    let colliding = dir.join("collide.json");
    std::fs::write(
        &colliding,
        r#"{"start": [5, 5], "obstacles": [{"x": 5, "y": 5, "r": 1.0}]}"#,
    )
    .unwrap();
    let out = pachs(&["plan", "--config", colliding.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid start state"));
}

#[test]
fn demo_runs_and_says_what_it_did() {
    let out = pachs(&["demo"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("pachs on toy: solved"), "{text}");
    assert!(text.contains("single-rollout on toy"), "{text}");
    // The shipped PushT model is an ensemble, and the demo says which models planned.
    assert!(
        text.contains("weights/pusht.safetensors, ensemble of 3 (own Q): pusht.safetensors")
            && text.contains("pusht_stage7.safetensors")
            && text.contains("pusht_stage9.safetensors"),
        "{text}"
    );
}

#[test]
fn train_and_eval_commands_work_end_to_end_and_refuse_bad_input() {
    let dir = crate::common::Scratch::new("pachs-cli", "train");
    let cfg = dir.join("cfg.json");
    std::fs::write(&cfg, r#"{"eval_episodes": 5, "log_every": 250}"#).unwrap();
    let d = dir.to_str().unwrap();
    let out = pachs(&[
        "train",
        "--domain",
        "toy",
        "--out",
        d,
        "--name",
        "t",
        "--steps",
        "1500",
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let v = json_ok(&out);
    assert_eq!(v["steps"], 1500);
    assert_eq!(v["eval"]["episodes"], 5);
    for f in ["t.safetensors", "t.json", "t_log.csv", "t_curves.svg"] {
        assert!(dir.join(f).exists(), "{f} written");
    }
    // The curves are drawn from the log (return and success against steps).
    let svg = std::fs::read_to_string(dir.join("t_curves.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("polyline"), "{svg}");
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("t.json")).unwrap()).unwrap();
    assert_eq!(
        card["provenance"]["config"]["log_every"], 250,
        "the config file was applied"
    );
    let w = dir.join("t.safetensors");
    let w = w.to_str().unwrap();
    let out = pachs(&[
        "eval",
        "--weights",
        w,
        "--domain",
        "toy",
        "--episodes",
        "5",
        "--json",
    ]);
    let e = json_ok(&out);
    assert_eq!(e["episodes"], 5);
    assert_eq!(
        e["successes"], v["eval"]["successes"],
        "eval agrees with the trainer's"
    );
    // Bad input: a model from another domain, zero episodes, unknown domain, bad config.
    let out = pachs(&[
        "eval",
        "--weights",
        w,
        "--domain",
        "pusht",
        "--episodes",
        "2",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("trained on `toy`"));
    let out = pachs(&["eval", "--weights", w, "--domain", "toy", "--episodes", "0"]);
    assert_eq!(out.status.code(), Some(2));
    let out = pachs(&["train", "--domain", "chess", "--out", d]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown task"));
    // A config refused before training: exit 2, its fault named.
    let refused = |config: &str, needle: &str| {
        std::fs::write(&cfg, config).unwrap();
        let out = pachs(&[
            "train",
            "--domain",
            "toy",
            "--out",
            d,
            "--config",
            cfg.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(2), "{config}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{config}: {err}");
    };
    refused(r#"{"total_steps": 0}"#, "total_steps");
    // A zero logging interval is refused, not a division by zero in the run.
    refused(r#"{"log_every": 0}"#, "log_every must be positive");
    // Unknown fields are refused.
    refused(r#"{"total_stepz": 10}"#, "total_stepz");
}

#[test]
fn demos_collects_a_loadable_file_and_refuses_bad_arguments() {
    let dir = crate::common::Scratch::new("pachs-cli", "demos");
    let file = dir.join("toy.demos");
    let f = file.to_str().unwrap();
    let out = pachs(&[
        "demos",
        "--domain",
        "toy",
        "--instances",
        "4",
        "--budget",
        "5000",
        "--threads",
        "1",
        "--out",
        f,
        "--json",
    ]);
    let v = json_ok(&out);
    use pachs::train::demos::Demos;
    let d = Demos::load(&file).unwrap();
    assert_eq!(v["transitions"].as_u64().unwrap() as usize, d.len());
    assert_eq!(v["report"]["instances"], 4);
    assert!(!d.is_empty() && d.domain == "toy");
    assert_eq!(
        v["report"]["searches"], 4,
        "one search per instance from its start"
    );
    // DAgger-style starts: a 3-step rollout reaches no toy goal, so each instance gets one
    // search from where its rollout came closest.
    let dagger = dir.join("dagger.demos");
    let out = pachs(&[
        "demos",
        "--domain",
        "toy",
        "--instances",
        "4",
        "--budget",
        "5000",
        "--threads",
        "1",
        "--from-rollout",
        "1",
        "--rollout-horizon",
        "3",
        "--out",
        dagger.to_str().unwrap(),
        "--json",
    ]);
    let v = json_ok(&out);
    assert_eq!(v["report"]["rollouts_solved"], 0, "{v}");
    assert_eq!(v["report"]["searches"], 4, "{v}");
    assert!(Demos::load(&dagger)
        .unwrap()
        .source
        .contains("3-step mean-action rollout"));
    // A bad budget, an unknown domain, a weights file that is not one, a negative w, a zero
    // rollout horizon, a horizon without rollouts: exit 2, no file.
    let bad = dir.join("bad.demos");
    let b = bad.to_str().unwrap();
    for args in [
        vec!["demos", "--domain", "toy", "--budget", "0", "--out", b],
        vec!["demos", "--domain", "chess", "--out", b],
        vec!["demos", "--domain", "toy", "--proposer", f, "--out", b],
        vec!["demos", "--domain", "toy", "--w", "-1", "--out", b],
        vec![
            "demos",
            "--domain",
            "toy",
            "--from-rollout",
            "1",
            "--rollout-horizon",
            "0",
            "--out",
            b,
        ],
        // A horizon without rollouts would be silently ignored: refused instead.
        vec![
            "demos",
            "--domain",
            "toy",
            "--rollout-horizon",
            "50",
            "--out",
            b,
        ],
    ] {
        let out = pachs(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!bad.exists(), "{args:?} wrote a file");
    }
    // The sampling spread is a trained proposer's, and positive: each refusal says why.
    let mut refusals = vec![(
        vec!["--domain", "toy", "--std-scale", "2"],
        "is a trained proposer's",
    )];
    for v in ["0", "-1", "NaN"] {
        refusals.push((
            vec![
                "--domain",
                "pusht",
                "--proposer",
                SHIPPED_PUSHT,
                "--std-scale",
                v,
            ],
            "must be finite and positive",
        ));
    }
    for (args, why) in refusals {
        let out = pachs(&[&["demos"], &args[..], &["--out", b]].concat());
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(why), "{args:?}: {err}");
        assert!(!bad.exists(), "{args:?} wrote a file");
    }
    // With a trained proposer the spread is the card's unless `--std-scale` sets it; the report
    // and the file's source say which, and the searches use it: the card's value given
    // explicitly collects the same demonstrations as no flag (one thread: deterministic), a
    // narrower spread other ones.
    let card: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(SHIPPED_PUSHT.replace(".safetensors", ".json")).unwrap(),
    )
    .unwrap();
    let card_spread = card["search"]["std_scale"].as_f64().unwrap();
    assert_ne!(
        card_spread, 1.0,
        "the comparison below needs a card spread other than 1"
    );
    let card_flag = card_spread.to_string();
    let mut collected = Vec::new();
    for (flag, want) in [
        (None, card_spread),
        (Some(card_flag.as_str()), card_spread),
        (Some("1"), 1.0),
    ] {
        let file = dir.join(format!("pusht-{}.demos", collected.len()));
        let mut args = vec![
            "demos",
            "--domain",
            "pusht",
            "--proposer",
            SHIPPED_PUSHT,
            "--instances",
            "2",
            "--budget",
            "3000",
            "--threads",
            "1",
            "--out",
            file.to_str().unwrap(),
            "--json",
        ];
        if let Some(s) = flag {
            args.extend(["--std-scale", s]);
        }
        let v = json_ok(&pachs(&args));
        assert_eq!(v["std_scale"].as_f64(), Some(want), "{v}");
        let d = Demos::load(&file).unwrap();
        assert_eq!(d.domain, "pusht");
        assert!(
            d.source.contains(&format!("sampling spread x {want}")),
            "{}",
            d.source
        );
        assert!(!d.is_empty());
        collected.push(d.action);
    }
    assert_eq!(
        collected[0], collected[1],
        "the card's spread is the default"
    );
    assert_ne!(
        collected[0], collected[2],
        "--std-scale 1 reached the proposer"
    );
}

#[test]
fn closed_loop_prints_the_episode_and_refuses_bad_input() {
    let out = pachs(&[
        "closed-loop",
        "--domain",
        "pusht",
        "--instance",
        "0",
        "--world",
        "none",
        "--budget-edges",
        "20000",
        "--budget-s",
        "60",
        "--threads",
        "1",
        "--json",
    ]);
    let v = json_ok(&out);
    for k in [
        "success",
        "end",
        "steps_executed",
        "plans",
        "planning_time_s",
        "final_overlap",
        "executed_cost",
        "world",
        "actions",
        "states",
    ] {
        assert!(v.get(k).is_some(), "missing `{k}` in {v}");
    }
    assert_eq!(v["world"], "model (no mismatch)");
    assert_eq!(
        v["planning_time_s"].as_array().unwrap().len() as u64,
        v["plans"].as_u64().unwrap()
    );
    if v["success"].as_bool().unwrap() {
        assert!(v["final_overlap"].as_f64().unwrap() >= 0.9);
    }
    // A held-out instance, in the harsh world (a short episode).
    let out = pachs(&[
        "closed-loop",
        "--domain",
        "pusht",
        "--instance-seed",
        "5",
        "--world",
        "harsh",
        "--budget-edges",
        "2000",
        "--threads",
        "1",
        "--max-actions",
        "5",
        "--json",
    ]);
    let v = json_ok(&out);
    assert_eq!(v["instance_seed"], 5);
    assert!(v["steps_executed"].as_u64().unwrap() <= 5);
    assert!(
        v["world"]
            .as_str()
            .unwrap()
            .contains("table friction 3 m/s^2"),
        "{}",
        v["world"]
    );
    let out = pachs(&[
        "closed-loop",
        "--domain",
        "panda-shelf",
        "--world",
        "perturbed",
        "--budget-s",
        "1",
        "--max-actions",
        "30",
        "--json",
    ]);
    let v = json_ok(&out);
    assert!(v["steps_executed"].as_u64().unwrap() <= 30);
    assert!(v["world"]
        .as_str()
        .unwrap()
        .contains("joint tracking noise"));
    let cases: &[(&[&str], &str)] = &[
        (
            &["closed-loop", "--domain", "pusht", "--horizon", "0"],
            "horizon",
        ),
        (
            &["closed-loop", "--domain", "pusht", "--budget-s", "0"],
            "plan_time_s",
        ),
        (&["closed-loop", "--domain", "mars"], "domain"),
        (
            &["closed-loop", "--domain", "pusht", "--world", "moon"],
            "unknown world",
        ),
        (
            &["closed-loop", "--domain", "pusht", "--algo", "astar"],
            "unknown algorithm",
        ),
        (
            &["closed-loop", "--domain", "pusht", "--variant", "sideways"],
            "unknown PushT variant",
        ),
        (
            &[
                "closed-loop",
                "--domain",
                "pusht",
                "--world-config",
                "/nonexistent.json",
            ],
            "cannot read",
        ),
        (
            &["experiments", "run", "--out", "/tmp/x", "--shard", "0/0"],
            "malformed shard",
        ),
        (
            &["experiments", "run", "--out", "/tmp/x", "--shard", "3/2"],
            "malformed shard",
        ),
        (
            &["experiments", "run", "--out", "/tmp/x", "--suite", "nope"],
            "unknown suite",
        ),
        (
            &["experiments", "report", "/nonexistent/dir"],
            "not a suite directory",
        ),
        (
            &["closed-loop", "--domain", "pusht", "--commit", "sometimes"],
            "unknown commit policy",
        ),
        (
            &[
                "closed-loop",
                "--domain",
                "panda-shelf",
                "--instance-seed",
                "3",
            ],
            "PushT's",
        ),
        (
            &["closed-loop", "--domain", "pusht", "--track-slack", "-1"],
            "track_slack",
        ),
        (
            &[
                "experiments",
                "run",
                "--out",
                "/tmp/x",
                "--only",
                "everything",
            ],
            "neither a table",
        ),
        (
            &["experiments", "run", "--out", "/tmp/x", "--world", "moon"],
            "unknown world",
        ),
    ];
    for (args, needle) in cases {
        let out = pachs(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{err}` lacks `{needle}`");
    }
}

/// The cluster files agree with the CLI: the Slurm array and the Kubernetes Job run as many
/// shards as they say, with `experiments run` flags the binary accepts.
#[test]
fn deploy_files_shard_the_suite_consistently() {
    let root = std::path::Path::new(crate::common::ROOT).join("deploy");
    let k8s = std::fs::read_to_string(root.join("k8s/experiments-job.yaml")).unwrap();
    let completions: usize = k8s
        .lines()
        .find_map(|l| l.trim().strip_prefix("completions:"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(k8s.contains(&format!(
        "--shard \"${{JOB_COMPLETION_INDEX}}/{completions}\""
    )));
    assert!(k8s.contains("completionMode: Indexed"));
    let slurm = std::fs::read_to_string(root.join("slurm/experiments.sbatch")).unwrap();
    assert!(slurm.contains("--shard \"${SLURM_ARRAY_TASK_ID}/${SHARDS}\""));
    let last: usize = slurm
        .lines()
        .find_map(|l| l.strip_prefix("#SBATCH --array=0-"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(slurm.contains(&format!("SHARDS=${{PACHS_SHARDS:-{}}}", last + 1)));
    assert_eq!(
        last + 1,
        completions,
        "both deploy files shard the same way"
    );
    // Every shard index the Job runs is one the CLI accepts, and together they list every run.
    let mut total = 0;
    for i in 0..completions {
        let out = pachs(&[
            "experiments",
            "list",
            "--suite",
            "paper",
            "--shard",
            &format!("{i}/{completions}"),
            "--threads",
            "8",
        ]);
        assert!(out.status.success());
        total += String::from_utf8_lossy(&out.stdout).lines().count();
    }
    let all = pachs(&["experiments", "list", "--suite", "paper", "--threads", "8"]);
    assert_eq!(total, String::from_utf8_lossy(&all.stdout).lines().count());
    assert_eq!(total, 5200);
}

#[cfg(feature = "wgpu")]
#[test]
fn the_fused_backend_without_an_adapter_is_a_clear_error_and_auto_falls_back() {
    // DX12 does not exist on Linux: with WGPU_BACKEND=dx12 there is no adapter for the kernel.
    let run = |backend: &str| {
        crate::common::bin()
            .args([
                "plan",
                "--domain",
                "pusht",
                "--instance",
                "0",
                "--weights",
                concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/pusht.safetensors"),
                "--backend",
                backend,
                "--budget-edges",
                "200",
                "--json",
            ])
            .env("WGPU_BACKEND", "dx12")
            .output()
            .expect("the binary runs")
    };
    let fused = run("fused");
    let err = String::from_utf8_lossy(&fused.stderr);
    assert!(!fused.status.success());
    assert!(
        err.contains("no usable wgpu adapter for the fused kernel"),
        "{err}"
    );
    let auto = run("auto");
    let err = String::from_utf8_lossy(&auto.stderr);
    assert!(auto.status.success(), "{err}");
    assert_eq!(
        err.matches("pachs: backend auto").count(),
        1,
        "one log line: {err}"
    );
    assert!(err.contains("cpu"), "{err}");
    // The CPU fallback is a choice with its reason, not an error.
    let line = err
        .lines()
        .find(|l| l.contains("pachs: backend auto"))
        .unwrap();
    assert!(
        line.starts_with("pachs: backend auto -> cpu (flex): no usable wgpu adapter"),
        "{line}"
    );
    assert!(!line.to_lowercase().contains("error"), "{line}");
    // An unknown kernel layout is the caller's error, also under auto (not a silent fallback
    // to another backend), with an adapter or without one (it is read before the adapter).
    for (backend, hide_adapters) in [("auto", false), ("fused", false), ("auto", true)] {
        let mut cmd = crate::common::bin();
        cmd.args(["plan", "--domain", "pusht", "--backend", backend])
            .args(["--budget-edges", "200", "--weights"])
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../weights/pusht.safetensors"
            ))
            .env("PACHS_FUSED_KERNEL", "tiles");
        if hide_adapters {
            cmd.env("WGPU_BACKEND", "dx12");
        }
        let out = cmd.output().expect("the binary runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{backend}: {err}");
        assert!(err.contains("unknown layout `tiles`"), "{backend}: {err}");
    }
}

/// `pachs plan` is a request on the library's `Planner`: the same request through the library
/// gives the same plan, and the flags map onto the request's fields.
#[test]
fn plan_is_a_planner_request() {
    use pachs::planner::{PlanRequest, Planner, PlannerConfig};
    let out = pachs(&[
        "plan",
        "--domain",
        "pusht",
        "--instance",
        "2",
        "--threads",
        "1",
        "--seed",
        "3",
        "--budget-edges",
        "2000",
        "--json",
    ]);
    let cli = json_ok(&out);
    let planner = Planner::new(PlannerConfig::default()).unwrap();
    let req: PlanRequest = serde_json::from_str(
        r#"{"domain": "pusht", "instance": 2, "proposer": "hand",
            "params": {"threads": 1, "seed": 3}, "budget": {"max_edges": 2000}}"#,
    )
    .unwrap();
    let lib = planner.plan(&req, None).unwrap();
    assert_eq!(cli["proposer"], lib["proposer"]);
    assert_eq!(cli["plan"]["actions"], lib["plan"]["actions"]);
    assert_eq!(cli["edges_evaluated"], lib["edges_evaluated"]);
    // An unknown critic is refused on every domain.
    for domain in ["toy", "pusht"] {
        let out = pachs(&["plan", "--domain", domain, "--critic", "sonar"]);
        assert_eq!(out.status.code(), Some(2), "{domain}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("unknown critic"),
            "{domain}"
        );
    }
    // A flag of another domain, or one only a model reads, is refused (exit 2, named in the
    // command line's words), not ignored: the planner checks the request, as it does for HTTP.
    let cases: &[(&[&str], &str)] = &[
        (
            &["plan", "--domain", "pusht", "--critic", "field"],
            "`--critic` applies to toy and panda-shelf requests, not pusht",
        ),
        (
            &["plan", "--domain", "toy", "--goal", "0.4,0.2,0.4"],
            "`--goal` applies to panda-shelf requests, not toy",
        ),
        (
            &["plan", "--domain", "pusht", "--goal", "0.4,0.2,0.4"],
            "`--goal` applies to panda-shelf requests, not pusht",
        ),
        (
            &["plan", "--domain", "toy", "--instance-seed", "3"],
            "`--instance-seed` applies to pusht requests, not toy",
        ),
        (
            &["plan", "--domain", "panda-shelf", "--instance-seed", "3"],
            "`--instance-seed` applies to pusht requests, not panda-shelf",
        ),
        (
            &["plan", "--domain", "panda-shelf", "--variant", "random"],
            "`--variant` applies to pusht requests, not panda-shelf",
        ),
        (
            &["plan", "--domain", "pusht", "--work-ms", "1"],
            "--work-ms is the toy domain's",
        ),
        (
            &["plan", "--std-scale", "2"],
            "--std-scale applies to a trained model",
        ),
        (
            &["plan", "--domain", "pusht", "--backend", "cpu"],
            "--backend applies to a trained model",
        ),
        (
            &["plan", "--domain", "pusht", "--layout", "cleanrl"],
            "--layout applies to a trained model",
        ),
    ];
    for (args, needle) in cases {
        let out = pachs(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    // The flags that map onto request fields of their own: a fresh PushT instance and a Panda
    // goal give the problems the library builds.
    let out = pachs(&[
        "plan",
        "--domain",
        "pusht",
        "--variant",
        "random",
        "--instance-seed",
        "7",
        "--algo",
        "single-rollout",
        "--json",
    ]);
    let v = json_ok(&out);
    let fresh = pachs::domain::pusht::PushTDomain::new(pachs::domain::pusht::instance(
        pachs::domain::pusht::Variant::Random,
        pachs::planner::FRESH_PUSHT + 7,
    ))
    .unwrap();
    use pachs::domain::Domain;
    assert_eq!(
        v["start"],
        serde_json::json!(fresh.state_to_vec(&fresh.start()))
    );
    // A PushT config file is the whole problem (no variant is sent beside it).
    let cfg = pachs::domain::pusht::instance(pachs::domain::pusht::Variant::Random, 5);
    let scratch = crate::common::Scratch::new("pachs-cli", "pusht-config");
    let file = scratch.join("instance.json");
    std::fs::write(&file, serde_json::to_string(&cfg).unwrap()).unwrap();
    let out = pachs(&[
        "plan",
        "--domain",
        "pusht",
        "--config",
        file.to_str().unwrap(),
        "--budget-edges",
        "500",
        "--json",
    ]);
    // ... and a variant beside it is refused (it would have been replaced silently).
    let beside = pachs(&[
        "plan",
        "--domain",
        "pusht",
        "--config",
        file.to_str().unwrap(),
        "--variant",
        "random",
    ]);
    assert_eq!(beside.status.code(), Some(2));
    let err = String::from_utf8_lossy(&beside.stderr);
    assert!(
        err.contains("--config is the whole problem") && err.contains("--variant"),
        "{err}"
    );
    let v = json_ok(&out);
    let d = pachs::domain::pusht::PushTDomain::new(cfg).unwrap();
    assert_eq!(v["start"], serde_json::json!(d.state_to_vec(&d.start())));
    let out = pachs(&[
        "plan",
        "--domain",
        "panda-shelf",
        "--goal",
        "0.45,0.2,0.45",
        "--budget-edges",
        "20000",
        "--json",
    ]);
    let v = json_ok(&out);
    assert_eq!(v["goal"]["target"], serde_json::json!([0.45, 0.2, 0.45]));
    // A trusted caller: the command line does not get the service's caps on settings.
    let out = pachs(&["plan", "--k", "2000", "--budget-edges", "200", "--json"]);
    json_ok(&out);
    let out = pachs(&[
        "plan",
        "--domain",
        "toy",
        "--instance",
        "u-trap",
        "--critic",
        "field",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `bench overshoot` measures each domain's searches against their limit and names the models
/// it measured (the shipped ones the planner loaded; none for the toy).
#[test]
fn bench_overshoot_reports_its_domains_and_models() {
    let out = pachs(&[
        "bench",
        "overshoot",
        "--domains",
        "toy,pusht",
        "--searches",
        "3",
        "--limit-ms",
        "5",
        "--json",
    ]);
    let v = json_ok(&out);
    let rows = v["domains"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{v}");
    for r in rows {
        assert_eq!(r["searches"], 3, "{r}");
        assert!(r["overshoot_p50_ms"].as_f64().unwrap().is_finite(), "{r}");
    }
    let w = v["weights"].as_object().unwrap();
    assert!(
        w["pusht"]
            .as_str()
            .is_some_and(|p| p.ends_with("weights/pusht.safetensors")),
        "{v}"
    );
    assert!(!w.contains_key("toy"), "{v}");
}

#[test]
fn render_draws_a_pusht_plan_of_the_shipped_ensemble_or_the_hand_proposer() {
    let dir = crate::common::Scratch::new("pachs-cli", "render");
    let out = dir.join("t.svg");
    let o = out.to_str().unwrap();
    // The shipped model (an ensemble) on a random-goal test instance, a small budget.
    let r = pachs(&[
        "render",
        "--domain",
        "pusht",
        "--variant",
        "random",
        "--instance",
        "3",
        "--weights",
        "weights/pusht.safetensors",
        "--budget",
        "300",
        "--out",
        o,
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let svg = std::fs::read_to_string(&out).unwrap();
    assert!(svg.starts_with("<svg"), "{svg:.200}");
    let title = svg.lines().nth(1).unwrap();
    let members =
        pachs::models::ensemble_members(&crate::common::root("weights/pusht.safetensors"))
            .unwrap()
            .len();
    assert!(members > 0, "the shipped PushT model is an ensemble");
    assert!(
        title.contains(&format!("(pusht.safetensors + {members} ensemble members)")),
        "{title}"
    );
    assert!(
        title.contains("random goal") && title.contains("PushT random goal #3:"),
        "{title}"
    );
    // An edge budget of 300 holds: the title reports at most that many edges evaluated.
    let edges: u64 = title
        .split(", ")
        .find_map(|p| p.strip_suffix(" edges</text>"))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no edge count in {title}"));
    assert!(edges > 0 && edges <= 300, "{title}");
    // The hand-made proposer on an obstacle instance: the obstacles are drawn.
    let r = pachs(&[
        "render",
        "--domain",
        "pusht",
        "--variant",
        "obstacles",
        "--instance",
        "0",
        "--budget",
        "200",
        "--out",
        o,
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let svg = std::fs::read_to_string(&out).unwrap();
    assert!(
        svg.lines().nth(1).unwrap().contains("PushT obstacles #0:"),
        "{svg:.300}"
    );
    assert!(svg.contains(r##"fill="#8a8a8a""##), "no obstacle drawn");
    // Flags that do not apply are refused, and nothing is written.
    std::fs::remove_file(&out).unwrap();
    for (args, needle) in [
        (
            &["--domain", "toy", "--variant", "random"][..],
            "--variant applies to pusht only",
        ),
        (
            &["--domain", "toy", "--weights", "weights/pusht.safetensors"][..],
            "the toy has no trained model",
        ),
        (
            &[
                "--domain",
                "pusht",
                "--weights",
                "weights/pusht.safetensors",
                "--critic",
                "field",
            ][..],
            "--critic",
        ),
        (
            &[
                "--domain",
                "pusht",
                "--weights",
                "weights/panda_shelf.safetensors",
            ][..],
            "panda-shelf",
        ),
        (
            &["--domain", "pusht", "--budget", "0"][..],
            "--budget must be positive",
        ),
        (
            &["--domain", "toy", "--budget", "500"][..],
            "--budget applies to panda-shelf and pusht",
        ),
        (
            &["--domain", "pusht", "--critic", "field"][..],
            "--critic applies to toy and panda-shelf",
        ),
        (
            &["--domain", "pusht", "--variant", "sideways"][..],
            "sideways",
        ),
    ] {
        let mut a = vec!["render", "--out", o];
        a.extend_from_slice(args);
        let r = pachs(&a);
        assert!(!r.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote {o}");
    }
}

/// `--success` is PushT's: refused on the other domains with the flag's name; on PushT it
/// changes the goal test (a block 3 mm off its goal towards the stem is solved at the start by
/// the exact overlap, not by ManiSkill's raster).
#[test]
fn the_success_flag_is_pushts_and_changes_the_goal_test() {
    let out = crate::common::pachs(&["plan", "--domain", "toy", "--success", "maniskill"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--success"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = crate::common::pachs(&[
        "closed-loop",
        "--domain",
        "panda-shelf",
        "--success",
        "maniskill",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--success"));
    let out = crate::common::pachs(&["plan", "--domain", "pusht", "--success", "pixels"]);
    assert_eq!(out.status.code(), Some(2));
    let g = pachs::domain::pusht::FIXED_GOAL;
    let cfg = pachs::domain::pusht::PushTConfig {
        start: pachs::domain::pusht::PushTState {
            pusher: [0.1, 0.25],
            block: pachs::domain::pusht::geometry::Pose2::new(
                g.x - g.yaw.sin() * 0.003,
                g.y + g.yaw.cos() * 0.003,
                g.yaw,
            ),
        },
        ..Default::default()
    };
    let dir = crate::common::Scratch::new("pachs-success", "cfg");
    let path = dir.join("near.json");
    std::fs::write(&path, serde_json::to_string(&cfg).unwrap()).unwrap();
    let p = path.to_str().unwrap();
    let run = |rule: &str| {
        crate::common::json_ok(&crate::common::pachs(&[
            "plan",
            "--domain",
            "pusht",
            "--config",
            p,
            "--success",
            rule,
            "--budget-edges",
            "500",
            "--threads",
            "1",
            "--json",
        ]))
    };
    let exact = run("exact");
    assert_eq!(
        (exact["solved"].clone(), exact["steps"].clone()),
        (true.into(), 0.into())
    );
    let raster = run("maniskill");
    assert_ne!(raster["steps"], 0, "{raster}");
}
