//! The `pachs` binary on what tests/shipped.rs tests in-process.

use crate::common::{json_ok, pachs as pachs_cli};
use pachs::policy::weights::ModelCard;

#[test]
fn the_cards_search_settings_are_the_defaults_of_bench_and_plan() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "trained",
            "--domain",
            "panda-shelf",
            "--instances",
            "2",
            "--budget",
            "2000",
            "--json",
        ];
        if !extra.contains(&"--algos") {
            args.extend_from_slice(&["--algos", "single-rollout,pachs"]);
        }
        args.extend_from_slice(extra);
        json_ok(&pachs_cli(&args))
    };
    let card = ModelCard::load(&crate::common::root("weights/panda_shelf.json")).expect("card");
    let search = card
        .search
        .expect("the shipped Panda card has search settings");
    let v = run(&[]);
    assert_eq!(v["std_scale"].as_f64().unwrap(), search.std_scale as f64);
    assert_eq!(v["w"].as_f64().unwrap(), search.w.unwrap());
    let algos: Vec<&str> = v["algorithms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["algorithm"].as_str().unwrap())
        .collect();
    assert_eq!(algos, ["single-rollout", "pachs"]);
    // PACHS's row scores its solutions with the values it ranked by, one per solution state;
    // the rollout has none to give.
    let (single, pachs_row) = (&v["algorithms"][0], &v["algorithms"][1]);
    assert!(pachs_row["solved"].as_u64().unwrap() > 0, "{pachs_row}");
    assert_eq!(
        pachs_row["ranked_spearman_states"],
        pachs_row["critic_spearman_states"]
    );
    assert!(pachs_row["ranked_spearman_states"].as_u64().unwrap() > 0);
    assert_eq!(single["ranked_spearman_states"], 0, "{single}");
    assert_eq!(
        v["k"].as_u64().unwrap() as usize,
        pachs::search::pachs::PachsConfig::default().k
    );
    // A flag wins over the card.
    let v = run(&["--std-scale", "2", "--w", "1.5", "--k", "2"]);
    assert_eq!(v["std_scale"].as_f64().unwrap(), 2.0);
    assert_eq!(v["w"].as_f64().unwrap(), 1.5);
    assert_eq!(v["k"].as_u64().unwrap(), 2);
    // `--k` reaches the searches: with the critic off PACHS evaluates every proposed edge and
    // beam search every sample (about 8 per expansion at the default K), so at most K = 2.
    let v = run(&["--k", "2", "--algos", "pachs-critic-off,beam"]);
    for a in v["algorithms"].as_array().unwrap() {
        let epe = a["edges_per_expansion"].as_f64().unwrap();
        assert!(
            epe > 0.0 && epe <= 2.0,
            "{}: edges per expansion {epe} with K = 2",
            a["algorithm"]
        );
    }
    // Epsilon-greedy OPEN: off by default (no random picks), and at epsilon 1 with the critic
    // off (every proposed edge evaluated, so OPEN holds several) the rows count the random picks.
    let picks = |v: &serde_json::Value| -> u64 {
        v["algorithms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["random_picks"].as_u64().expect("random_picks"))
            .sum()
    };
    let v = run(&["--algos", "pachs-critic-off"]);
    // At w = 0 the critic's values ordered nothing: no ranked Spearman.
    assert!(v["algorithms"][0]["ranked_spearman"].is_null(), "{v}");
    assert_eq!(v["algorithms"][0]["ranked_spearman_states"], 0);
    assert_eq!(v["epsilon"].as_f64().unwrap(), 0.0);
    assert_eq!(picks(&v), 0);
    let v = run(&["--algos", "pachs-critic-off", "--epsilon", "1"]);
    assert_eq!(v["epsilon"].as_f64().unwrap(), 1.0);
    assert!(picks(&v) > 0, "{v}");
    // K = 0 is refused.
    let out = pachs_cli(&["bench", "trained", "--domain", "panda-shelf", "--k", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--k and --threads must be positive"));
    // An unknown algorithm name is refused.
    let out = pachs_cli(&[
        "bench",
        "trained",
        "--domain",
        "panda-shelf",
        "--algos",
        "dijkstra",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn bench_trained_plans_pusht_on_another_lattice_when_asked() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "trained",
            "--domain",
            "pusht",
            "--variant",
            "random",
            "--instances",
            "1",
            "--budget",
            "200",
            "--algos",
            "pachs",
            "--json",
        ];
        args.extend_from_slice(extra);
        pachs_cli(&args)
    };
    let json = |out: std::process::Output| json_ok(&out);
    let default = pachs::domain::pusht::PushTConfig::default();
    let v = json(run(&[]));
    assert_eq!(
        v["key_resolution"].as_f64().unwrap(),
        default.key_resolution
    );
    assert_eq!(
        v["yaw_resolution"].as_f64().unwrap(),
        default.yaw_resolution
    );
    // The instances' domains carry the cell asked for (the other one stays the domain's).
    assert_ne!(default.key_resolution, 0.02);
    let v = json(run(&["--key-resolution", "0.02"]));
    assert_eq!(v["key_resolution"].as_f64().unwrap(), 0.02);
    assert_eq!(
        v["yaw_resolution"].as_f64().unwrap(),
        default.yaw_resolution
    );
    assert!(v["algorithms"][0]["mean_edges_evaluated"].as_f64().unwrap() > 0.0);
    let v = json(run(&["--yaw-resolution", "0.2"]));
    assert_eq!(
        v["key_resolution"].as_f64().unwrap(),
        default.key_resolution
    );
    assert_eq!(v["yaw_resolution"].as_f64().unwrap(), 0.2);
    // A cell that is not positive is the domain's refusal; off PushT the flags are refused.
    let out = run(&["--yaw-resolution", "0"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("yaw_resolution"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = pachs_cli(&[
        "bench",
        "trained",
        "--domain",
        "panda-shelf",
        "--key-resolution",
        "0.01",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("apply to pusht only"));
}
