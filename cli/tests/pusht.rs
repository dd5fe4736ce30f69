//! The `pachs` binary on what tests/pusht.rs tests in-process.

use pachs::domain::pusht::geometry::AREA;
use pachs::domain::pusht::PushTConfig;

#[test]
fn a_model_of_the_old_frame_is_refused_with_the_reason() {
    use pachs::policy::weights::ModelCard;
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../weights/pusht.json"
    ))
    .unwrap();
    let mut card: ModelCard = serde_json::from_str(&text).unwrap();
    card.observation_version = 1;
    let e = card
        .check_for(
            "pusht",
            ("pusht", pachs::domain::pusht::OBSERVATION_VERSION),
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("half a turn") && e.contains("v1"), "{e}");
    card.observation_version = pachs::domain::pusht::OBSERVATION_VERSION;
    card.check_for("pusht", ("pusht", 2)).unwrap();
    assert!(card.check_for("panda-shelf", ("panda-shelf", 1)).is_err());
    // Through the CLI: a copy of the shipped weights with a v1 card is refused, exit 2.
    let dir = crate::common::Scratch::new("pachs-pusht", "v1");
    let w = dir.join("old.safetensors");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/pusht.safetensors"),
        &w,
    )
    .unwrap();
    card.observation_version = 1;
    card.save(&ModelCard::path_for(&w)).unwrap();
    let out = crate::common::bin()
        .args(["plan", "--domain", "pusht", "--instance", "0", "--weights"])
        .arg(&w)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("half a turn"));
}

#[test]
fn the_pusht_cli_prints_overlap_and_plans() {
    let run = |args: &[&str]| crate::common::bin().args(args).output().unwrap();
    let out = run(&[
        "pusht",
        "overlap",
        "--pose",
        "-0.156,-0.1,5.235987755982989",
        "--json",
    ]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["overlap"], 1.0);
    assert_eq!(v["success"], true);
    let out = run(&[
        "pusht",
        "overlap",
        "--pose",
        "0,0,0",
        "--goal",
        "0.025,0,0",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((v["overlap"].as_f64().unwrap() - (0.175 * 0.05 + 0.025 * 0.15) / AREA).abs() < 1e-12);
    let out = run(&["pusht", "overlap", "--pose", "0,0"]);
    assert_eq!(out.status.code(), Some(2));
    for variant in ["fixed", "random", "obstacles"] {
        let out = run(&[
            "plan",
            "--domain",
            "pusht",
            "--variant",
            variant,
            "--instance",
            "3",
            "--algo",
            "single-rollout",
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{variant}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["domain"], "pusht");
        assert_eq!(v["plan"]["states"][0].as_array().unwrap().len(), 5);
    }
    let out = run(&[
        "plan",
        "--domain",
        "pusht",
        "--variant",
        "obstacles",
        "--instance-seed",
        "12",
        "--algo",
        "pachs",
        "--budget-edges",
        "300",
        "--json",
    ]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["edges_evaluated"].as_u64().unwrap() <= 300);
    // The instance `--instance-seed` draws is the one `plan --instance-seed` plans on.
    let start = v["start"].clone();
    let out = run(&[
        "pusht",
        "instances",
        "--variant",
        "obstacles",
        "--instance-seed",
        "12",
    ]);
    assert!(out.status.success());
    let inst: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let inst: PushTConfig = serde_json::from_value(inst["instances"][0].clone()).unwrap();
    let s = inst.start;
    assert_eq!(
        start,
        serde_json::json!([s.pusher[0], s.pusher[1], s.block.x, s.block.y, s.block.yaw])
    );
    assert!(!inst.obstacles.is_empty());
    // ManiSkill's raster rule on the command line.
    let out = run(&[
        "pusht",
        "overlap",
        "--pose",
        "-0.156,-0.1,5.235987755982989",
        "--rule",
        "maniskill",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["overlap"], 782.0 / 825.0);
    assert_eq!(v["rule"], "maniskill");
    let out = run(&["pusht", "overlap", "--pose", "0,0,0", "--rule", "pixels"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(&["plan", "--domain", "pusht", "--variant", "sideways"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown PushT variant"));
}
