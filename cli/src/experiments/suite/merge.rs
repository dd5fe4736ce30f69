//! Joining the shard directories of one suite into one directory.

use super::manifest::Manifest;
use super::results::{read_results, RunResult};
use super::{io_err, write_atomic, Suite, SuiteError};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// What [`merge`] did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MergeSummary {
    /// Results written.
    pub results: usize,
    /// Runs of the suite with no result in any shard.
    pub missing: usize,
}

/// Joins shard directories of one suite into `out` (which must not hold results yet): results
/// in suite order, a manifest for the whole suite.
pub fn merge(shards: &[PathBuf], out: &Path) -> Result<MergeSummary, SuiteError> {
    if shards.is_empty() {
        return Err(SuiteError::InvalidOption(
            "no shard directories given".into(),
        ));
    }
    if out.join("results.jsonl").exists() || out.join("manifest.json").exists() {
        return Err(SuiteError::InvalidOption(format!(
            "{} already holds results: merge into a new directory",
            out.display()
        )));
    }
    let mut first: Option<Manifest> = None;
    let mut seen_shards = HashSet::new();
    let mut by_id: HashMap<String, RunResult> = HashMap::new();
    for dir in shards {
        let m = Manifest::load(dir)?
            .ok_or_else(|| SuiteError::NotASuiteDir(dir.display().to_string()))?;
        if let Some(f) = &first {
            let same = Manifest {
                shard: m.shard,
                ..f.clone()
            };
            if same != m {
                return Err(SuiteError::OtherSuite {
                    dir: dir.display().to_string(),
                    found: m.describe(),
                    expected: f.describe(),
                });
            }
        }
        if let (Some(f), Some(a), Some(b)) = (&first, first.as_ref().and_then(|f| f.shard), m.shard)
        {
            if a.count != b.count {
                return Err(SuiteError::OtherSuite {
                    dir: dir.display().to_string(),
                    found: m.describe(),
                    expected: format!("a shard of {} like {}", a.count, f.describe()),
                });
            }
        }
        if !seen_shards.insert(m.shard) {
            return Err(SuiteError::InvalidOption(format!(
                "shard {} given twice ({})",
                m.shard.map_or("all".into(), |s| s.to_string()),
                dir.display()
            )));
        }
        for r in read_results(dir)?.0 {
            if by_id.insert(r.id.clone(), r).is_some() {
                return Err(SuiteError::InvalidOption(format!(
                    "a run appears in two shard directories ({})",
                    dir.display()
                )));
            }
        }
        first.get_or_insert(m);
    }
    let m = first.expect("at least one shard");
    let mut suite = Suite::new(&m.suite, Some(m.instances), m.threads)?.with_world(&m.world)?;
    if !m.only.is_empty() {
        suite = suite.only(&m.only)?;
    }
    if suite.fingerprint() != m.fingerprint {
        return Err(SuiteError::OtherSuite {
            dir: shards[0].display().to_string(),
            found: format!("suite `{}` as defined by another version", m.suite),
            expected: format!("suite `{}` of this build", m.suite),
        });
    }
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let mut text = String::new();
    let mut written = 0;
    let mut missing = 0;
    for spec in &suite.runs {
        match by_id.get(&spec.id()) {
            Some(r) => {
                text.push_str(&serde_json::to_string(r).expect("result"));
                text.push('\n');
                written += 1;
            }
            None => missing += 1,
        }
    }
    write_atomic(&out.join("results.jsonl"), text.as_bytes())?;
    let manifest = Manifest { shard: None, ..m };
    write_atomic(
        &out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)
            .expect("manifest")
            .as_bytes(),
    )?;
    Ok(MergeSummary {
        results: written,
        missing,
    })
}
