//! The `pachs` binary on what tests/panda.rs tests in-process.

#[test]
fn the_panda_cli_prints_fk_and_checks() {
    let out = crate::common::bin()
        .args(["panda", "fk", "--q", "0,0,0,0,0,0,0", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let flange = &v["flange"]["position"];
    assert!(
        (flange[0].as_f64().unwrap() - 0.088).abs() < 1e-9
            && (flange[2].as_f64().unwrap() - 0.926).abs() < 1e-9
    );
    assert_eq!(v["links"].as_array().unwrap().len(), 8);
    let q = v["flange"]["quaternion_xyzw"].as_array().unwrap();
    let norm: f64 = q.iter().map(|x| x.as_f64().unwrap().powi(2)).sum();
    assert!((norm - 1.0).abs() < 1e-9);
    let out = crate::common::bin()
        .args([
            "panda",
            "check",
            "--q",
            "0,-1.6,0,-2.52,0,0.916,0.673",
            "--json",
        ])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["valid"], true);
    assert!(v["min_clearance"].as_f64().unwrap() > 0.0);
    let out = crate::common::bin()
        .args(["panda", "check", "--q", "0,0,0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("7 joint angles"));
    let out = crate::common::bin()
        .args([
            "plan",
            "--domain",
            "panda-shelf",
            "--instance",
            "0",
            "--algo",
            "pachs",
            "--threads",
            "2",
            "--budget-edges",
            "50000",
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
    assert_eq!(v["solved"], true);
    assert_eq!(v["plan"]["states"][0].as_array().unwrap().len(), 7);
    let out = crate::common::bin()
        .args(["plan", "--domain", "panda-shelf", "--goal", "3,0,0.5"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("reach"));
}
