//! The `pachs` binary on what tests/pytorch.rs tests in-process: `pachs inspect` on a `.pt` file.

use crate::common::{close, pt_fixture as fixture, pt_reference as reference, rows};

#[test]
fn inspect_reads_a_pt_file_and_prints_pytorchs_numbers() {
    let r = reference("maniskill_new.pt");
    let (obs, act) = (rows(&r["obs"]), rows(&r["action"]));
    let join = |v: &[f32]| {
        v.iter()
            .map(|x| format!("{x}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    let out = crate::common::bin()
        .args(["inspect", "--weights"])
        .arg(fixture("maniskill_new.pt"))
        .args(["--layout", "maniskill", "--json", "--obs"])
        .arg(join(&obs[1]))
        .arg("--action")
        .arg(join(&act[1]))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["obs_normalised"], true);
    let q1 = v["inspection"]["q1"].as_f64().unwrap() as f32;
    assert!(close(q1, r["q1"][1].as_f64().unwrap() as f32), "{v}");
    let m0 = v["inspection"]["mean_action"][0].as_f64().unwrap() as f32;
    assert!(close(m0, rows(&r["mean_action"])[1][0]), "{v}");
}
