//! Key layouts of checkpoints: our key names, and the mapping of ManiSkill's keys onto them
//! (`pachs` and `cleanrl` share our names).

use super::{ObsNorm, Raw, WeightsError};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// Key naming of a checkpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Ours (= CleanRL's names with `actor.`/`qf1.`/`qf2.` prefixes).
    #[default]
    Pachs,
    /// CleanRL `sac_continuous_action.py`, converted to one safetensors file.
    Cleanrl,
    /// ManiSkill's SAC baseline (Sequential keys, either layout; see the module docs), as its
    /// own `.pt` checkpoint or converted to one safetensors file.
    Maniskill,
}

impl std::str::FromStr for Layout {
    type Err = WeightsError;
    fn from_str(s: &str) -> Result<Self, WeightsError> {
        match s {
            "pachs" => Ok(Layout::Pachs),
            "cleanrl" => Ok(Layout::Cleanrl),
            "maniskill" => Ok(Layout::Maniskill),
            other => Err(WeightsError::Layout(other.into())),
        }
    }
}

pub(super) fn actor_layer(i: usize) -> String {
    format!("actor.fc{}", i + 1)
}
pub(super) fn q_layer(q: &str, i: usize) -> String {
    format!("{q}.fc{}", i + 1)
}
pub(super) fn q_norm(q: &str, i: usize) -> String {
    format!("{q}.ln{}", i + 1)
}

/// Maps a checkpoint's keys in `layout` onto ours.
pub(super) fn canonicalise(
    raw: Raw,
    layout: Layout,
    epsilon: Option<f64>,
) -> Result<(Raw, Option<ObsNorm>), WeightsError> {
    match layout {
        Layout::Pachs | Layout::Cleanrl => Ok((raw, None)),
        Layout::Maniskill => canonicalise_maniskill(raw, epsilon),
    }
}

/// Renames a ManiSkill checkpoint's keys to ours and takes out its observation normalisation.
///
/// ManiSkill's SAC baseline has written two layouts (`examples/baselines/sac/sac.py`):
/// the older `{actor, qf1, qf2, log_alpha}` with `Sequential` keys `net.0, net.2, ..`, and the
/// newer `{actor, qfs: [q0, q1], log_alpha, obs_rms}` whose Q nets interleave `LayerNorm`s
/// (`Linear, LayerNorm, ReLU` per hidden layer: `net.0, net.1, net.3, net.4, ..`; a `Dropout`
/// shifts the indices but has no tensors). Both are read the same way: the layers of a
/// `Sequential` are walked in index order, a 2-D `weight` starting a Linear and a 1-D one a
/// LayerNorm after the Linear before it. `obs_rms` (`mean`, `var`, `epsilon`) becomes our
/// `(obs - mean) / sqrt(var + epsilon)`; `log_alpha` is dropped.
fn canonicalise_maniskill(
    raw: Raw,
    epsilon: Option<f64>,
) -> Result<(Raw, Option<ObsNorm>), WeightsError> {
    let mut raw = raw;
    // The `qfs` list of the newer layout: exactly two critics.
    let qfs: BTreeSet<usize> = raw
        .keys()
        .filter_map(|k| k.strip_prefix("qfs.")?.split('.').next()?.parse().ok())
        .collect();
    if !qfs.is_empty() {
        if qfs != BTreeSet::from([0, 1]) {
            return Err(WeightsError::Unsupported(format!(
                "the checkpoint's `qfs` holds Q networks {qfs:?} (ManiSkill `num_q` = {}); \
                 pachs's critic is a twin Q (num_q = 2)",
                qfs.len()
            )));
        }
        if raw
            .keys()
            .any(|k| k.starts_with("qf1.") || k.starts_with("qf2."))
        {
            return Err(WeightsError::Malformed(
                "both `qfs` and `qf1`/`qf2` tensors present".into(),
            ));
        }
        raw = raw
            .into_iter()
            .map(|(k, v)| {
                let k = if let Some(r) = k.strip_prefix("qfs.0.") {
                    format!("qf1.{r}")
                } else if let Some(r) = k.strip_prefix("qfs.1.") {
                    format!("qf2.{r}")
                } else {
                    k
                };
                (k, v)
            })
            .collect();
    }
    if let Some(k) = raw.keys().find(|k| k.contains(".state_projection.")) {
        return Err(WeightsError::Unsupported(format!(
            "`{k}`: a state projection (ManiSkill `*_state_projection_dim`) is not supported"
        )));
    }
    raw.remove("log_alpha");
    // Observation normalisation.
    let obs_norm = match (raw.remove("obs_rms.mean"), raw.remove("obs_rms.var")) {
        (None, None) => None,
        (Some((ms, mean)), Some((vs, var))) => {
            if ms.len() != 1 || vs != ms {
                return Err(WeightsError::Shape {
                    key: "obs_rms.var".into(),
                    found: vs,
                    expected: format!("{ms:?} (the shape of obs_rms.mean, 1-D)"),
                });
            }
            let eps = epsilon.ok_or_else(|| WeightsError::Missing("obs_rms.epsilon".into()))?;
            let std: Vec<f32> = var
                .iter()
                .map(|v| (*v as f64 + eps).sqrt() as f32)
                .collect();
            Some(ObsNorm { mean, std })
        }
        (Some(_), None) => return Err(WeightsError::Missing("obs_rms.var".into())),
        (None, Some(_)) => return Err(WeightsError::Missing("obs_rms.mean".into())),
    };
    for (from, to, is_q) in [
        ("actor.backbone", "actor", false),
        ("qf1.net", "qf1", true),
        ("qf2.net", "qf2", true),
    ] {
        raw = rename_sequential(raw, from, to, is_q)?;
    }
    Ok((raw, obs_norm))
}

/// Renames `from.N.{weight,bias}` (a `Sequential`) to `to.fcK` / `to.lnK`, in index order.
fn rename_sequential(raw: Raw, from: &str, to: &str, is_q: bool) -> Result<Raw, WeightsError> {
    let prefix = format!("{from}.");
    let index =
        |k: &str| -> Option<usize> { k.strip_prefix(&prefix)?.split('.').next()?.parse().ok() };
    let indices: BTreeSet<usize> = raw.keys().filter_map(|k| index(k)).collect();
    let mut names: BTreeMap<usize, String> = BTreeMap::new();
    let mut linears = 0;
    let mut last_was_linear = false;
    for i in &indices {
        let wk = format!("{prefix}{i}.weight");
        let rank = raw.get(&wk).map(|(s, _)| s.len());
        match rank {
            Some(2) => {
                linears += 1;
                names.insert(*i, format!("{to}.fc{linears}"));
                last_was_linear = true;
            }
            Some(1) if is_q && last_was_linear => {
                names.insert(*i, format!("{to}.ln{linears}"));
                last_was_linear = false;
            }
            Some(1) => {
                return Err(WeightsError::Unsupported(format!(
                    "`{wk}`: a normalisation layer where the layout has none (only after a \
                     Q network's Linear)"
                )))
            }
            _ => {
                return Err(WeightsError::Malformed(format!(
                    "`{prefix}{i}.*`: expected a Linear or LayerNorm with a `weight`"
                )))
            }
        }
    }
    Ok(raw
        .into_iter()
        .map(
            |(k, v)| match index(&k).and_then(|i| names.get(&i).map(|n| (i, n))) {
                Some((i, n)) => {
                    let rest = &k[prefix.len() + i.to_string().len()..];
                    (format!("{n}{rest}"), v)
                }
                None => (k, v),
            },
        )
        .collect())
}
