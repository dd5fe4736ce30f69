//! The experiment suite: shards, resumable result directories, merge, report.

use pachs_cli::experiments::report;
use pachs_cli::experiments::suite::{self, read_results, RunContext, Shard, Suite, SuiteError};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pachs-exp-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn quick() -> Suite {
    Suite::new("quick", None, 1).unwrap()
}

fn run(s: &Suite, shard: Shard, dir: &Path) -> Result<suite::RunSummary, SuiteError> {
    suite::run(s, shard, dir, &RunContext::default(), |_, _, _| {})
}

#[test]
fn shards_parse_strictly_and_partition_the_suite() {
    for bad in ["0/0", "3/2", "2/2", "a/b", "1", "-1/3", "1/3/4", ""] {
        assert!(
            matches!(bad.parse::<Shard>(), Err(SuiteError::BadShard(_))),
            "`{bad}` accepted"
        );
    }
    assert_eq!(
        "1/3".parse::<Shard>().unwrap(),
        Shard { index: 1, count: 3 }
    );
    let s = quick();
    let mut ids: Vec<String> = (0..3)
        .flat_map(|i| {
            s.shard(Shard { index: i, count: 3 })
                .into_iter()
                .map(|r| r.id())
        })
        .collect();
    assert_eq!(ids.len(), s.runs.len());
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), s.runs.len(), "no run in two shards, ids unique");
    assert!(matches!(
        Suite::new("nope", None, 1),
        Err(SuiteError::UnknownSuite(_))
    ));
    assert!(Suite::new("quick", Some(0), 1).is_err());
    assert!(Suite::new("quick", None, 0).is_err());
    // The paper suite has every cell: 4 open-loop rows x 5 algorithms, 4 closed-loop rows
    // (Panda-Shelf and the three PushT variants) x 3, and the sweep's 4 other budgets x 5
    // algorithms, 100 instances each.
    let p = Suite::new("paper", None, 2).unwrap();
    assert_eq!(p.runs.len(), (4 * 5 + 4 * 3 + 4 * 5) * 100);
    // The closed loop's world is part of every closed run's id (maniskill unless named), so
    // results of two worlds never resume into each other; `only` keeps tables and algorithms.
    assert_eq!(p.world, "maniskill");
    let closed: Vec<String> = p
        .runs
        .iter()
        .filter(|r| r.table == "closed")
        .map(|r| r.id())
        .collect();
    assert!(
        closed.iter().all(|id| id.contains("-wmaniskill")),
        "{:?}",
        &closed[..2]
    );
    let harsh = Suite::new("paper", None, 2)
        .unwrap()
        .with_world("harsh")
        .unwrap();
    assert!(harsh.runs.iter().any(|r| r.id().contains("-wharsh")));
    assert_ne!(harsh.fingerprint(), p.fingerprint());
    assert!(Suite::new("paper", None, 2)
        .unwrap()
        .with_world("moon")
        .is_err());
    let only = Suite::new("paper", Some(3), 2)
        .unwrap()
        .only(&["closed".into(), "pachs".into()])
        .unwrap();
    assert_eq!(only.runs.len(), 4 * 3);
    assert!(only
        .runs
        .iter()
        .all(|r| r.table == "closed" && r.algorithm == pachs::search::Algorithm::Pachs));
    let fixed = Suite::new("paper", Some(3), 2)
        .unwrap()
        .only(&["closed".into(), "fixed".into()])
        .unwrap();
    assert_eq!(fixed.runs.len(), 3 * 3);
    assert!(fixed.runs.iter().all(|r| r.variant == "fixed"));
    for bad in [
        vec!["everything".to_string()],
        vec!["closed".into(), "epase".into()],
    ] {
        assert!(
            Suite::new("paper", Some(3), 2).unwrap().only(&bad).is_err(),
            "{bad:?}"
        );
    }
}

/// Three shards, merged, give the unsharded run's results (one thread, fixed seeds); a rerun
/// skips everything; the report holds the table with the paper's numbers and the four plots.
#[test]
fn three_merged_shards_equal_the_unsharded_run() {
    let s = quick();
    let whole = tmp("whole");
    let sum = run(&s, Shard::ALL, &whole).unwrap();
    assert_eq!(
        (sum.runs, sum.ran, sum.skipped),
        (s.runs.len(), s.runs.len(), 0)
    );
    let dirs: Vec<PathBuf> = (0..3).map(|i| tmp(&format!("shard{i}"))).collect();
    for (i, d) in dirs.iter().enumerate() {
        run(&s, Shard { index: i, count: 3 }, d).unwrap();
    }
    let merged = tmp("merged");
    let m = suite::merge(&dirs, &merged).unwrap();
    assert_eq!((m.results, m.missing), (s.runs.len(), 0));
    let (a, _, _) = read_results(&whole).unwrap();
    let (b, _, _) = read_results(&merged).unwrap();
    let ka: Vec<_> = a.iter().map(|r| r.outcome_key()).collect();
    let kb: Vec<_> = b.iter().map(|r| r.outcome_key()).collect();
    assert_eq!(ka, kb);
    assert!(
        a.iter().any(|r| r.success),
        "something is solved in the quick suite"
    );
    assert!(a.iter().any(|r| r.spec.table == "closed" && r.plans >= 1));
    // A rerun runs nothing.
    let again = run(&s, Shard::ALL, &whole).unwrap();
    assert_eq!((again.ran, again.skipped), (0, s.runs.len()));
    // Merging into a directory with results, or a shard twice, is refused.
    assert!(suite::merge(&dirs, &merged).is_err());
    let dup = vec![dirs[0].clone(), dirs[0].clone()];
    assert!(suite::merge(&dup, &tmp("dup")).is_err());
    // The report.
    let files = report::write(&merged).unwrap();
    assert_eq!(files.len(), 5, "{files:?}");
    let md = std::fs::read_to_string(merged.join("report.md")).unwrap();
    assert!(
        md.contains("| pusht fixed |") && md.contains("· 93"),
        "{md}"
    );
    assert!(md.contains("Closed loop"));
    for f in &files[1..] {
        let svg = std::fs::read_to_string(f).unwrap();
        assert!(
            svg.starts_with("<svg") || svg.contains("<svg"),
            "{}",
            f.display()
        );
    }
    for d in dirs.iter().chain([&whole, &merged]) {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A half-written last line is cut off and its run redone; a complete malformed line, another
/// suite's directory and another shard's directory are refused with nothing rewritten.
#[test]
fn resume_repairs_a_half_line_and_refuses_foreign_directories() {
    let s = Suite::new("quick", Some(1), 1).unwrap();
    let dir = tmp("resume");
    run(&s, Shard { index: 0, count: 4 }, &dir).unwrap();
    let path = dir.join("results.jsonl");
    let full = std::fs::read(&path).unwrap();
    let lines: Vec<&[u8]> = full.split_inclusive(|&b| b == b'\n').collect();
    assert!(lines.len() >= 3);
    // Kill the last run mid-write: keep half of its line.
    let last = lines[lines.len() - 1];
    let keep = full.len() - last.len() + last.len() / 2;
    std::fs::write(&path, &full[..keep]).unwrap();
    let sum = run(&s, Shard { index: 0, count: 4 }, &dir).unwrap();
    assert!(sum.repaired_half_line);
    assert_eq!(sum.ran, 1);
    let (after, _, partial) = read_results(&dir).unwrap();
    assert!(!partial);
    assert_eq!(after.len(), lines.len());
    let before: Vec<u8> = full[..full.len() - last.len()].to_vec();
    assert!(
        std::fs::read(&path).unwrap().starts_with(&before),
        "the complete lines are untouched"
    );
    // Another shard, another suite, another instance count: refused, file untouched.
    let snapshot = std::fs::read(&path).unwrap();
    for (suite, shard) in [
        (
            Suite::new("quick", Some(1), 1).unwrap(),
            Shard { index: 1, count: 4 },
        ),
        (
            Suite::new("quick", Some(2), 1).unwrap(),
            Shard { index: 0, count: 4 },
        ),
        (
            Suite::new("paper", Some(1), 1).unwrap(),
            Shard { index: 0, count: 4 },
        ),
    ] {
        let e = run(&suite, shard, &dir).unwrap_err();
        assert!(matches!(e, SuiteError::OtherSuite { .. }), "{e}");
    }
    assert_eq!(std::fs::read(&path).unwrap(), snapshot);
    // A complete line that is not a result: refused with its line number, nothing rewritten.
    let mut bad = snapshot.clone();
    bad.extend_from_slice(b"{\"not\": \"a result\"}\n");
    std::fs::write(&path, &bad).unwrap();
    let e = run(&s, Shard { index: 0, count: 4 }, &dir).unwrap_err();
    assert!(
        matches!(&e, SuiteError::Malformed { line, .. } if *line == lines.len() + 1),
        "{e}"
    );
    assert_eq!(std::fs::read(&path).unwrap(), bad);
    // Results without a manifest are refused too.
    std::fs::remove_file(dir.join("manifest.json")).unwrap();
    assert!(matches!(
        run(&s, Shard { index: 0, count: 4 }, &dir),
        Err(SuiteError::OtherSuite { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Shard directories of different shard counts do not merge.
#[test]
fn merge_refuses_mixed_shard_counts() {
    let s = Suite::new("quick", Some(1), 1).unwrap();
    let (a, b) = (tmp("mix-a"), tmp("mix-b"));
    run(&s, Shard { index: 0, count: 2 }, &a).unwrap();
    run(&s, Shard { index: 1, count: 3 }, &b).unwrap();
    let e = suite::merge(&[a.clone(), b.clone()], &tmp("mix-out")).unwrap_err();
    assert!(matches!(e, SuiteError::OtherSuite { .. }), "{e}");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}
