//! A suite directory's `manifest.json`: what suite, shard and models its results are of.

use super::execute::RunContext;
use super::spec::{first_world, Shard};
use super::{io_err, Suite, SuiteError, FORMAT, FORMAT_VERSION};
use pachs::models;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A directory's `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub version: u32,
    /// The suite's name.
    pub suite: String,
    /// Instances per cell.
    pub instances: usize,
    /// Threads per search.
    pub threads: usize,
    /// The shard (`None`: the whole suite, e.g. after a merge).
    pub shard: Option<Shard>,
    /// [`Suite::fingerprint`].
    pub fingerprint: String,
    /// The closed-loop world ([`Suite::world`]; absent in manifests written before it was
    /// named: `perturbed`).
    #[serde(default = "first_world")]
    pub world: String,
    /// [`Suite::only`] (absent: every run).
    #[serde(default)]
    pub only: Vec<String>,
    /// The weights of each domain: path and an FNV-1a hash of the file (a rerun with another
    /// model is refused).
    #[serde(default)]
    pub models: std::collections::BTreeMap<String, String>,
}

impl Manifest {
    /// The manifest of `shard` of `suite` with the models `ctx` names (or the shipped ones).
    pub(super) fn of(suite: &Suite, shard: Option<Shard>, ctx: &RunContext) -> Manifest {
        let models = pachs::domain::DomainKind::ALL
            .into_iter()
            .filter(|d| d.shipped_model().is_some())
            .map(|d| d.name())
            .filter_map(|d| {
                let path = ctx
                    .weights
                    .get(d)
                    .cloned()
                    .or_else(|| models::shipped_for(d))?;
                let hash = std::fs::read(&path)
                    .map_or(0, |b| pachs::util::Fnv1a::new().write(&b).finish());
                Some((d.to_string(), format!("{} {hash:016x}", path.display())))
            })
            .collect();
        Manifest {
            models,
            format: FORMAT.into(),
            version: FORMAT_VERSION,
            suite: suite.name.clone(),
            instances: suite.instances,
            threads: suite.threads,
            shard,
            fingerprint: suite.fingerprint(),
            world: suite.world.clone(),
            only: suite.only.clone(),
        }
    }

    /// One line naming the suite, its options, shard and models (for refusals).
    pub(super) fn describe(&self) -> String {
        format!(
            "suite `{}` ({} instances, {} threads, world {}, only {:?}, shard {}, models {:?})",
            self.suite,
            self.instances,
            self.threads,
            self.world,
            self.only,
            self.shard.map_or("all".into(), |s| s.to_string()),
            self.models
        )
    }

    /// Reads `dir/manifest.json` (`None` when absent).
    pub fn load(dir: &Path) -> Result<Option<Manifest>, SuiteError> {
        let path = dir.join("manifest.json");
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| SuiteError::Malformed {
            file: path.display().to_string(),
            line: 1,
            reason: format!("not a {FORMAT} manifest: {e}"),
        })?;
        if m.format != FORMAT || m.version != FORMAT_VERSION {
            return Err(SuiteError::Malformed {
                file: path.display().to_string(),
                line: 1,
                reason: format!(
                    "format {} v{}, expected {FORMAT} v{FORMAT_VERSION}",
                    m.format, m.version
                ),
            });
        }
        Ok(Some(m))
    }
}
