//! The `pachs` binary on what tests/models.rs tests in-process.

use burn::tensor::Device;
use pachs::policy::sac::{SacConfig, SacModel};
use pachs::policy::weights::{self};

#[test]
fn the_cli_inspects_weights_and_plans_with_them() {
    let dir = crate::common::Scratch::new("pachs-models", "cli");
    let path = dir.join("toy.safetensors");
    let cfg = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![16, 16],
        critic_hidden: vec![16, 16],
        ..SacConfig::default()
    };
    let model = SacModel::init(&cfg, &Device::flex());
    weights::save(&model, &path).unwrap();
    let expect = model.inspect(
        &cfg,
        &Device::flex(),
        &[1.0, 2.0, 9.0, 9.0, 8.0, 7.0],
        Some(&[0.5, -0.5]),
    );
    let out = crate::common::bin()
        .args([
            "inspect",
            "--weights",
            path.to_str().unwrap(),
            "--obs",
            "1,2,9,9,8,7",
            "--action",
            "0.5,-0.5",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((v["inspection"]["q1"].as_f64().unwrap() - expect.q1 as f64).abs() < 1e-6);
    assert!(
        (v["inspection"]["mean_action"][1].as_f64().unwrap() - expect.mean_action[1] as f64).abs()
            < 1e-6
    );
    let out = crate::common::bin()
        .args([
            "inspect",
            "--weights",
            path.to_str().unwrap(),
            "--obs",
            "1,2,3",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("the model takes 6"));
    let out = crate::common::bin()
        .args([
            "plan",
            "--domain",
            "toy",
            "--instance",
            "open-field",
            "--weights",
            path.to_str().unwrap(),
            "--backend",
            "cpu",
            "--threads",
            "4",
            "--budget-edges",
            "500",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["proposer"].as_str().unwrap().contains("dispatched"));
    assert!(v["dispatch"]["stats"]["requests"].as_u64().unwrap() > 0);
    // A model for another domain is refused with a clear error.
    let out = crate::common::bin()
        .args([
            "plan",
            "--domain",
            "panda-shelf",
            "--weights",
            path.to_str().unwrap(),
            "--backend",
            "cpu",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("observations of 6"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A corrupt file is refused with a clear error.
    std::fs::write(&path, b"garbage").unwrap();
    let out = crate::common::bin()
        .args([
            "plan",
            "--weights",
            path.to_str().unwrap(),
            "--backend",
            "cpu",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("malformed"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
