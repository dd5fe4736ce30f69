//! The ManiSkill bridge (`bridges/maniskill`) for real: installs its environment (a venv with
//! mani-skill and a private Mesa 25 lavapipe, cached in `$PACHS_MANISKILL_HOME`, by default
//! `~/.cache/pachs-maniskill`; cold about 2 minutes, most of it torch's wheels) and runs
//! `bridges/maniskill/test_bridge.py`: two short PushT-v1 episodes, ManiSkill (PhysX on the CPU)
//! executing, `pachs serve` (this build's binary) on 127.0.0.1 planning over HTTP.
//!
//! CI sets `PACHS_REQUIRE_MANISKILL=1`: the install must then succeed. Elsewhere the test skips
//! (saying so) when the environment is not installed, so that a `cargo test` without network
//! access stays green.

use std::path::Path;
use std::process::Command;

#[test]
fn the_maniskill_bridge_runs_pusht_v1_episodes_through_pachs_serve() {
    let root = std::path::Path::new(crate::common::ROOT);
    let bridge = root.join("bridges/maniskill");
    let required = std::env::var("PACHS_REQUIRE_MANISKILL").is_ok_and(|v| v == "1");
    let home = std::env::var("PACHS_MANISKILL_HOME").unwrap_or_else(|_| {
        format!(
            "{}/.cache/pachs-maniskill",
            std::env::var("HOME").unwrap_or_default()
        )
    });
    if !required && !Path::new(&home).join("installed").exists() {
        eprintln!(
            "skipped: the ManiSkill bridge is not installed (bridges/maniskill/install.sh; \
             PACHS_REQUIRE_MANISKILL=1 makes this test install it)"
        );
        return;
    }
    let t = std::time::Instant::now();
    let install = Command::new(bridge.join("install.sh")).output().unwrap();
    assert!(
        install.status.success(),
        "install.sh failed:\n{}",
        String::from_utf8_lossy(&install.stderr)
    );
    eprintln!(
        "bridges/maniskill/install.sh: {:.0} s",
        t.elapsed().as_secs_f64()
    );
    let out = Command::new("bash")
        .arg("-c")
        .arg("source bridges/maniskill/env.sh && python bridges/maniskill/test_bridge.py")
        .current_dir(root)
        .env("PACHS_BIN", env!("CARGO_BIN_EXE_pachs"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "test_bridge.py failed:\n{err}");
    assert!(err.contains("bridge test: ok"), "{err}");
    eprintln!("{err}");
}
