//! Weights on disk: safetensors plus a JSON model card beside it.
//!
//! ## Our layout (`pachs`)
//!
//! One safetensors file whose keys carry the prefixes `actor.`, `qf1.`, `qf2.` before the
//! trainer's own names, PyTorch conventions (a Linear's weight is `[out, in]`; Burn's is
//! `[in, out]`, transposed on load and on save):
//!
//! * actor: `actor.fc1` .. `actor.fcN` (hidden), `actor.fc_mean`, `actor.fc_logstd`
//!   (`.weight`, `.bias`), `actor.action_scale`, `actor.action_bias` — CleanRL's
//!   `sac_continuous_action.py` names (it has N = 2);
//! * critics: `qf1.fc1` .. `qf1.fcN` (hidden), `qf1.fc{N+1}` (output), optional LayerNorms
//!   `qf1.ln1` .. `qf1.lnN` (`.weight`, `.bias`); the same for `qf2`.
//!
//! `cleanrl` is the same layout. `maniskill` maps ManiSkill's SAC baseline
//! (`examples/baselines/sac/sac.py`), both of its layouts: the older one saves
//! `{actor, qf1, qf2, log_alpha}` with `Sequential` keys (`actor.backbone.{0,2,..}`,
//! `qf1.net.{0,2,..}`), the newer one `{actor, qfs: [q0, q1], log_alpha, obs_rms}` with a
//! LayerNorm after each hidden Linear of the Q nets (`qfs.0.net.{0,1,3,4,..}`) and a running
//! observation normalisation, which is returned with the model ([`load_checkpoint`]) and
//! applied by the proposer. Layers are found by walking a `Sequential` in index order, so a
//! `Dropout` between them (no tensors) is fine; a state projection, or more than two Q
//! networks, is refused ([`WeightsError::Unsupported`]).
//!
//! ## Files
//!
//! Safetensors and PyTorch `torch.save` files are told apart by content ([`sniff`]). PyTorch
//! files are read with Burn's `pytorch-reader` (the reader inside burn-store), which needs a
//! dict at the root: nested dicts and lists flatten with dots (`qfs.0.net.0.weight`), which is
//! how ManiSkill's checkpoints and a dict of CleanRL state dicts load directly. A CleanRL
//! `.cleanrl_model` holds the tuple `(actor, qf1, qf2)` instead; the loader refuses it and says
//! to convert it, either to a dict ([`CLEANRL_TUPLE_CONVERSION`]) or to one safetensors file
//! with two lines of Python:
//!
//! ```python
//! import torch, safetensors.torch as st
//! a, q1, q2 = torch.load("run.cleanrl_model"); st.save_file({**{"actor."+k: v for k, v in a.items()}, **{"qf1."+k: v for k, v in q1.items()}, **{"qf2."+k: v for k, v in q2.items()}}, "model.safetensors")
//! ```
//!
//! (`scripts/make_pt_fixtures.py` runs both conversions on a real `torch.save` file; the tests
//! load the results and compare with PyTorch's outputs.)
//!
//! Everything is checked on load, each failure a [`WeightsError`] naming the problem:
//! truncated or malformed files, missing and extra keys, dtypes other than f32/f64 (f16 and
//! bf16 included), shapes that do not chain, NaN or infinite values, and a model card that
//! disagrees with the tensors (or with the file's `obs_rms`).

use super::ensemble::EnsembleQ;
use super::sac::{Actor, QNet, SacConfig, SacModel};
use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Why weights could not be loaded or saved.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum WeightsError {
    /// The file cannot be read or written.
    #[error("cannot access {path}: {reason}")]
    Io {
        /// The path.
        path: String,
        /// The OS error.
        reason: String,
    },
    /// Not a safetensors file, or truncated.
    #[error("malformed or truncated safetensors file: {0}")]
    Malformed(String),
    /// A tensor the layout needs is missing.
    #[error("missing tensor `{0}`")]
    Missing(String),
    /// Tensors the layout does not use.
    #[error("unexpected tensors: {0:?}")]
    Extra(Vec<String>),
    /// A dtype other than f32 or f64.
    #[error("tensor `{key}` has dtype {dtype}, expected F32 (or F64)")]
    Dtype {
        /// The tensor.
        key: String,
        /// Its dtype.
        dtype: String,
    },
    /// A tensor of the wrong shape.
    #[error("tensor `{key}` has shape {found:?}, expected {expected}")]
    Shape {
        /// The tensor.
        key: String,
        /// Its shape.
        found: Vec<usize>,
        /// What was expected.
        expected: String,
    },
    /// NaN or infinite values.
    #[error("tensor `{key}` holds {count} non-finite values")]
    NonFinite {
        /// The tensor.
        key: String,
        /// How many.
        count: usize,
    },
    /// The model card disagrees with the tensors or is malformed.
    #[error("model card: {0}")]
    Card(String),
    /// The weights are sound but cannot run on the backend asked for (no such device, a
    /// fused kernel this build lacks or too small for the networks, a bad kernel setting).
    #[error("backend: {0}")]
    Backend(String),
    /// An unknown layout name.
    #[error("unknown layout `{0}` (pachs, cleanrl, maniskill)")]
    Layout(String),
    /// A checkpoint this loader understands but cannot map onto the SAC model (a tuple at the
    /// root, more than two Q networks, a state projection, ...); the message says what to do.
    #[error("unsupported checkpoint: {0}")]
    Unsupported(String),
}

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

fn actor_layer(i: usize) -> String {
    format!("actor.fc{}", i + 1)
}
fn q_layer(q: &str, i: usize) -> String {
    format!("{q}.fc{}", i + 1)
}
fn q_norm(q: &str, i: usize) -> String {
    format!("{q}.ln{}", i + 1)
}

/// How to turn the critic's output into the search's cost-to-go.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QSign {
    /// Q is a return trained on negated costs (the usual case): cost-to-go = `-Q * q_scale`.
    NegatedCost,
    /// Q already is a cost: cost-to-go = `Q * q_scale`.
    Cost,
}

/// Observation normalisation applied before the networks: `(obs - mean) / std`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation (positive).
    pub std: Vec<f32>,
}

/// One term of a shaping potential, computed from the raw (unnormalised) observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PotentialTerm {
    /// `weight * |obs[indices]|` (Euclidean norm).
    Norm {
        /// Observation indices.
        indices: Vec<usize>,
        /// Weight (cost units per unit of the norm).
        weight: f32,
    },
    /// `weight * |obs[a] - obs[b]|`.
    NormDiff {
        /// First indices.
        a: Vec<usize>,
        /// Second indices (as many as `a`).
        b: Vec<usize>,
        /// Weight.
        weight: f32,
    },
    /// `weight * |atan2(obs[sin], obs[cos])|` (an angle error given as cos and sin).
    Angle {
        /// Index of the cosine.
        cos: usize,
        /// Index of the sine.
        sin: usize,
        /// Weight.
        weight: f32,
    },
}

/// A shaping potential `Phi(obs) = -sum(terms)` (non-positive, zero at the goal): training on
/// `r + gamma * Phi(s') - Phi(s)` keeps the optimal policy (Ng et al., 1999) and shifts Q by
/// `-Phi(s)`, which the proposer adds back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Potential {
    /// The terms.
    pub terms: Vec<PotentialTerm>,
}

impl Potential {
    /// `Phi(obs)` for one raw observation.
    pub fn phi(&self, obs: &[f32]) -> f32 {
        let norm = |v: &mut dyn Iterator<Item = f32>| v.map(|x| x * x).sum::<f32>().sqrt();
        -self
            .terms
            .iter()
            .map(|t| match t {
                PotentialTerm::Norm { indices, weight } => {
                    weight * norm(&mut indices.iter().map(|i| obs[*i]))
                }
                PotentialTerm::NormDiff { a, b, weight } => {
                    weight * norm(&mut a.iter().zip(b).map(|(i, j)| obs[*i] - obs[*j]))
                }
                PotentialTerm::Angle { cos, sin, weight } => {
                    weight * obs[*sin].atan2(obs[*cos]).abs()
                }
            })
            .sum::<f32>()
    }

    /// Every index below `obs_dim`, every weight finite and non-negative.
    pub fn check(&self, obs_dim: usize) -> Result<(), String> {
        for t in &self.terms {
            let (idx, w): (Vec<usize>, f32) = match t {
                PotentialTerm::Norm { indices, weight } => (indices.clone(), *weight),
                PotentialTerm::NormDiff { a, b, weight } => {
                    if a.len() != b.len() {
                        return Err(format!(
                            "norm_diff term with {} and {} indices",
                            a.len(),
                            b.len()
                        ));
                    }
                    (a.iter().chain(b).copied().collect(), *weight)
                }
                PotentialTerm::Angle { cos, sin, weight } => (vec![*cos, *sin], *weight),
            };
            if let Some(i) = idx.iter().find(|i| **i >= obs_dim) {
                return Err(format!(
                    "potential index {i} is outside the observation (length {obs_dim})"
                ));
            }
            if !(w.is_finite() && w >= 0.0) {
                return Err(format!(
                    "potential weight {w} must be finite and non-negative"
                ));
            }
        }
        Ok(())
    }
}

/// The JSON model card that sits beside a weights file (`model.safetensors` →
/// `model.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    /// Domain name the model was trained on (`toy`, `panda-shelf`, `pusht`).
    pub domain: String,
    /// Observation layout name and version (the domain's documented contract).
    pub observation_layout: String,
    /// Observation layout version.
    pub observation_version: u32,
    /// Network shapes and constants.
    pub sac: SacConfig,
    /// Sign convention of Q.
    pub q_sign: QSign,
    /// Scale from Q units to the search's cost units.
    #[serde(default = "one")]
    pub q_scale: f32,
    /// Observation normalisation, if the trainer used one.
    #[serde(default)]
    pub obs_norm: Option<ObsNorm>,
    /// Potential-based shaping the critic was trained with, if any: the network's Q is then
    /// `Q - Phi(obs)`, and the cost-to-go is recovered as `-(Q * q_scale) - Phi(obs)`.
    #[serde(default)]
    pub potential: Option<Potential>,
    /// The search settings that suit this model (proposal spread, the critic's step cost),
    /// which `pachs plan` and `pachs bench trained` apply unless told otherwise.
    #[serde(default)]
    pub search: Option<SearchDefaults>,
    /// Where the weights come from (trainer, run, steps, machine, evaluation): free-form.
    #[serde(default)]
    pub provenance: BTreeMap<String, serde_json::Value>,
}

fn one() -> f32 {
    1.0
}

/// Search settings chosen for a model and written in its card (see [`ModelCard::search`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchDefaults {
    /// Multiplier of the actor's sampling standard deviation
    /// ([`crate::policy::network::NetworkProposer::with_std_scale`]).
    pub std_scale: f32,
    /// The per-step time cost the critic was trained with, added to every edge's cost in `g`
    /// ([`crate::search::pachs::PachsConfig::step_cost`]).
    pub step_cost: f64,
    /// Heuristic weight `w` (`None`: the command's default).
    pub w: Option<f64>,
    /// Progressive-widening rounds ([`crate::search::pachs::PachsConfig::widen`]).
    pub widen: u32,
    /// Other trained models that propose and score beside this one in every search
    /// ([`crate::policy::ensemble::Ensemble`]): weights files, relative to this card's folder
    /// unless absolute, each with its own card (same domain, observation layout and
    /// `step_cost`, no ensemble of its own), each listed once and none this model itself
    /// ([`crate::models::check_model_for`]). Empty: this model alone.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub ensemble: Vec<String>,
    /// How the ensemble's members' critics score the proposals (`mean` of all, or each
    /// proposer's `own`); ignored without `ensemble`.
    pub ensemble_q: EnsembleQ,
}

impl Default for SearchDefaults {
    fn default() -> Self {
        SearchDefaults {
            std_scale: 1.0,
            step_cost: 0.0,
            w: None,
            widen: 0,
            ensemble: Vec::new(),
            ensemble_q: EnsembleQ::default(),
        }
    }
}

/// The heuristic weight a trained model's searches use when neither its card
/// ([`SearchDefaults::w`]) nor the caller names one.
pub const MODEL_W: f64 = 5.0;

impl SearchDefaults {
    /// Rejects values the search cannot use.
    pub fn check(&self) -> Result<(), String> {
        if !(self.std_scale.is_finite() && self.std_scale > 0.0) {
            return Err(format!(
                "search.std_scale must be finite and positive, got {}",
                self.std_scale
            ));
        }
        if !(self.step_cost.is_finite() && self.step_cost >= 0.0) {
            return Err(format!(
                "search.step_cost must be finite and non-negative, got {}",
                self.step_cost
            ));
        }
        if let Some(w) = self.w {
            if !(w.is_finite() && w >= 0.0) {
                return Err(format!("search.w must be finite and non-negative, got {w}"));
            }
        }
        if self.ensemble.iter().any(|m| m.trim().is_empty()) {
            return Err("search.ensemble names an empty path".into());
        }
        Ok(())
    }
}

impl ModelCard {
    /// The card path beside a weights path.
    pub fn path_for(weights: &Path) -> std::path::PathBuf {
        weights.with_extension("json")
    }

    /// Fails unless the card is of `domain` with observation layout `layout` (name, version):
    /// a model of another observation layout reads its inputs differently, so its actions and
    /// values mean nothing there.
    pub fn check_for(&self, domain: &str, layout: (&str, u32)) -> Result<(), WeightsError> {
        if self.domain != domain || self.observation_layout != layout.0 {
            return Err(WeightsError::Card(format!(
                "the model was trained on `{}` (observation layout `{}`), not `{domain}`",
                self.domain, self.observation_layout
            )));
        }
        if self.observation_version != layout.1 {
            let why = if layout.0 == "pusht" && self.observation_version == 1 {
                ": layout v1 had the T block turned by half a turn against ManiSkill's frame (v2), so its poses name other placements; retrain on v2"
            } else {
                ""
            };
            return Err(WeightsError::Card(format!(
                "the model was trained on observation layout `{}` v{}, this build's `{domain}` gives v{}{why}",
                self.observation_layout, self.observation_version, layout.1
            )));
        }
        Ok(())
    }

    /// Reads and checks a card.
    pub fn load(path: &Path) -> Result<ModelCard, WeightsError> {
        let text = std::fs::read_to_string(path).map_err(|e| WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let card: ModelCard = serde_json::from_str(&text)
            .map_err(|e| WeightsError::Card(format!("{}: {e}", path.display())))?;
        card.check()?;
        Ok(card)
    }

    /// Writes the card.
    pub fn save(&self, path: &Path) -> Result<(), WeightsError> {
        let text = serde_json::to_string_pretty(self).expect("cards serialise");
        std::fs::write(path, text).map_err(|e| WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }

    /// Internal consistency (dimensions, scales, normalisation).
    pub fn check(&self) -> Result<(), WeightsError> {
        let s = &self.sac;
        if s.obs_dim == 0 || s.act_dim == 0 {
            return Err(WeightsError::Card(format!(
                "obs_dim {} and act_dim {} must be positive",
                s.obs_dim, s.act_dim
            )));
        }
        if !(self.q_scale.is_finite() && self.q_scale > 0.0) {
            return Err(WeightsError::Card(format!(
                "q_scale must be positive and finite, got {}",
                self.q_scale
            )));
        }
        if !(s.log_std_min.is_finite()
            && s.log_std_max.is_finite()
            && s.log_std_min < s.log_std_max)
        {
            return Err(WeightsError::Card(format!(
                "log-std bounds [{}, {}] are not an interval",
                s.log_std_min, s.log_std_max
            )));
        }
        if let Some(p) = &self.potential {
            p.check(s.obs_dim).map_err(WeightsError::Card)?;
        }
        if let Some(d) = &self.search {
            d.check().map_err(WeightsError::Card)?;
        }
        if let Some(n) = &self.obs_norm {
            if n.mean.len() != s.obs_dim || n.std.len() != s.obs_dim {
                return Err(WeightsError::Card(format!(
                    "obs_norm has {} means and {} stds for obs_dim {}",
                    n.mean.len(),
                    n.std.len(),
                    s.obs_dim
                )));
            }
            if !n.std.iter().all(|v| v.is_finite() && *v > 0.0)
                || !n.mean.iter().all(|v| v.is_finite())
            {
                return Err(WeightsError::Card(
                    "obs_norm values must be finite, stds positive".into(),
                ));
            }
        }
        Ok(())
    }
}

/// A checkpoint's tensors as `f32` with their shapes, by key.
type Raw = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Adds one tensor to `raw`, refusing NaN and infinite values.
fn insert_checked(
    raw: &mut Raw,
    key: String,
    shape: Vec<usize>,
    values: Vec<f32>,
) -> Result<(), WeightsError> {
    let bad = values.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(WeightsError::NonFinite { key, count: bad });
    }
    raw.insert(key, (shape, values));
    Ok(())
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn f64s_as_f32(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32)
        .collect()
}

/// The tensors of a safetensors file.
fn parse_safetensors(bytes: &[u8]) -> Result<Raw, WeightsError> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Malformed(format!("{e:?}")))?;
    let mut raw = Raw::new();
    for (key, view) in st.tensors() {
        let values = match view.dtype() {
            Dtype::F32 => f32s(view.data()),
            Dtype::F64 => f64s_as_f32(view.data()),
            other => {
                return Err(WeightsError::Dtype {
                    key,
                    dtype: format!("{other:?}"),
                })
            }
        };
        insert_checked(&mut raw, key, view.shape().to_vec(), values)?;
    }
    Ok(raw)
}

/// The two-line conversion of a CleanRL `.cleanrl_model` (a tuple at the root) to a `.pt`
/// with a dict at the root, which this loader reads.
pub const CLEANRL_TUPLE_CONVERSION: &str = "python -c \"import sys, torch; \
torch.save(dict(zip(['actor', 'qf1', 'qf2'], torch.load(sys.argv[1]))), sys.argv[2])\" \
run.cleanrl_model model.pt";

/// The tensors of a PyTorch checkpoint (`torch.save` of a dict; nested dicts and lists
/// flatten with dots: `qfs.0.net.0.weight`), read with Burn's `pytorch-reader`, plus the
/// `obs_rms.epsilon` float when the checkpoint has one.
fn parse_pytorch(path: &Path) -> Result<(Raw, Option<f64>), WeightsError> {
    use pytorch_reader::{DType, PickleValue, PytorchError, PytorchReader};
    let convert = |e: PytorchError| match e {
        PytorchError::InvalidFormat(m) if m.contains("found tuple") => {
            WeightsError::Unsupported(format!(
                "{m}. A CleanRL `.cleanrl_model` holds the tuple (actor, qf1, qf2); \
                 convert it to a dict first: {CLEANRL_TUPLE_CONVERSION}"
            ))
        }
        PytorchError::Io(e) if e.kind() == std::io::ErrorKind::NotFound => WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        },
        other => WeightsError::Malformed(format!("PyTorch file {}: {other}", path.display())),
    };
    let reader = PytorchReader::new(path).map_err(convert)?;
    let mut raw = Raw::new();
    let mut tensors: Vec<_> = reader.tensors().iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(b.0));
    for (key, t) in tensors {
        let bytes = t.read().map_err(|e| {
            WeightsError::Malformed(format!("PyTorch file {}: {e}", path.display()))
        })?;
        let values = match t.dtype() {
            DType::F32 => f32s(&bytes),
            DType::F64 => f64s_as_f32(&bytes),
            other => {
                return Err(WeightsError::Dtype {
                    key: key.clone(),
                    dtype: format!("{other:?}"),
                })
            }
        };
        insert_checked(&mut raw, key.clone(), t.shape().to_vec(), values)?;
    }
    let epsilon = if raw.contains_key("obs_rms.mean") {
        match PytorchReader::read_pickle_data(path, Some("obs_rms")).map_err(convert)? {
            PickleValue::Dict(d) => match d.get("epsilon") {
                Some(PickleValue::Float(e)) => Some(*e),
                Some(PickleValue::Int(e)) => Some(*e as f64),
                _ => None,
            },
            _ => None,
        }
    } else {
        None
    };
    Ok((raw, epsilon))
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

/// A checkpoint's tensors, with the keys the loader has used.
struct Tensors {
    map: Raw,
    used: BTreeSet<String>,
}

impl Tensors {
    fn new(map: Raw) -> Tensors {
        Tensors {
            map,
            used: BTreeSet::new(),
        }
    }

    fn has(&self, key: &str) -> bool {
        self.map.contains_key(key)
    }

    fn take(&mut self, key: &str) -> Result<(Vec<usize>, Vec<f32>), WeightsError> {
        let v = self
            .map
            .get(key)
            .cloned()
            .ok_or_else(|| WeightsError::Missing(key.into()))?;
        self.used.insert(key.into());
        Ok(v)
    }

    fn shape_of(&self, key: &str) -> Result<Vec<usize>, WeightsError> {
        self.map
            .get(key)
            .map(|v| v.0.clone())
            .ok_or_else(|| WeightsError::Missing(key.into()))
    }

    /// A Linear from `key.weight` `[out, in]` and `key.bias` `[out]`, with `input` checked.
    fn linear(
        &mut self,
        key: &str,
        input: usize,
        output: Option<usize>,
        device: &Device,
    ) -> Result<Linear, WeightsError> {
        let wk = format!("{key}.weight");
        let (shape, w) = self.take(&wk)?;
        if shape.len() != 2 || shape[1] != input || output.is_some_and(|o| o != shape[0]) {
            let expected = match output {
                Some(o) => format!("[{o}, {input}]"),
                None => format!("[_, {input}]"),
            };
            return Err(WeightsError::Shape {
                key: wk,
                found: shape,
                expected,
            });
        }
        let out = shape[0];
        let bk = format!("{key}.bias");
        let (bshape, b) = self.take(&bk)?;
        if bshape != [out] {
            return Err(WeightsError::Shape {
                key: bk,
                found: bshape,
                expected: format!("[{out}]"),
            });
        }
        // PyTorch [out, in] -> Burn [in, out].
        let mut t = vec![0.0f32; input * out];
        for o in 0..out {
            for i in 0..input {
                t[i * out + o] = w[o * input + i];
            }
        }
        let mut lin = LinearConfig::new(input, out).init(device);
        lin.weight =
            Param::from_tensor(Tensor::from_data(TensorData::new(t, [input, out]), device));
        lin.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b, [out]),
            device,
        )));
        Ok(lin)
    }

    fn vector(
        &mut self,
        key: &str,
        n: usize,
        device: &Device,
    ) -> Result<Param<Tensor<1>>, WeightsError> {
        let (shape, v) = self.take(key)?;
        if shape != [n] {
            return Err(WeightsError::Shape {
                key: key.into(),
                found: shape,
                expected: format!("[{n}]"),
            });
        }
        Ok(Param::from_tensor(Tensor::from_data(
            TensorData::new(v, [n]),
            device,
        )))
    }

    fn layer_norm(
        &mut self,
        key: &str,
        n: usize,
        device: &Device,
    ) -> Result<LayerNorm, WeightsError> {
        let mut ln = LayerNormConfig::new(n).init(device);
        ln.gamma = self.vector(&format!("{key}.weight"), n, device)?;
        ln.beta = Some(self.vector(&format!("{key}.bias"), n, device)?);
        Ok(ln)
    }
}

/// Infers the hidden sizes of a chain of layers from their weight shapes.
fn hidden_sizes(t: &Tensors, key: impl Fn(usize) -> String, stop_at_last: bool) -> Vec<usize> {
    let mut sizes = Vec::new();
    let mut i = 0;
    while let Ok(s) = t.shape_of(&format!("{}.weight", key(i))) {
        sizes.push(s.first().copied().unwrap_or(0));
        i += 1;
    }
    if stop_at_last {
        sizes.pop(); // the last layer of a Q network is its output
    }
    sizes
}

fn load_qnet(
    t: &mut Tensors,
    q: &str,
    cfg: &SacConfig,
    device: &Device,
) -> Result<QNet, WeightsError> {
    let mut d = cfg.obs_dim + cfg.act_dim;
    let mut hidden = Vec::new();
    let mut norms = Vec::new();
    for (i, &h) in cfg.critic_hidden.iter().enumerate() {
        hidden.push(t.linear(&q_layer(q, i), d, Some(h), device)?);
        if cfg.critic_layer_norm {
            norms.push(t.layer_norm(&q_norm(q, i), h, device)?);
        }
        d = h;
    }
    let out = t.linear(&q_layer(q, cfg.critic_hidden.len()), d, Some(1), device)?;
    Ok(QNet { hidden, norms, out })
}

/// How a checkpoint file is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// One safetensors file.
    Safetensors,
    /// A PyTorch `torch.save` file (`.pt`, `.pth`).
    Pytorch,
}

/// A loaded checkpoint: the model, its shapes, and the observation normalisation the file
/// itself carries (ManiSkill's `obs_rms`), if any.
#[derive(Debug)]
pub struct Checkpoint {
    /// The networks.
    pub model: SacModel,
    /// Their shapes and constants.
    pub cfg: SacConfig,
    /// The file's own observation normalisation (a model card may carry one too).
    pub obs_norm: Option<ObsNorm>,
    /// How the file was stored.
    pub format: Format,
}

/// Tells safetensors from PyTorch files by their first bytes: safetensors starts with an
/// 8-byte header length and then the JSON header's `{`; `torch.save` writes a ZIP archive
/// (`PK\x03\x04`), or, before PyTorch 1.6, a pickle stream (`\x80`) or a TAR archive.
pub fn sniff(bytes: &[u8]) -> Option<Format> {
    if bytes.len() >= 9 && bytes[8] == b'{' {
        Some(Format::Safetensors)
    } else if bytes.starts_with(b"PK\x03\x04")
        || bytes.first() == Some(&0x80)
        || bytes.get(257..262) == Some(b"ustar".as_slice())
    {
        Some(Format::Pytorch)
    } else {
        None
    }
}

/// Maps a checkpoint's keys in `layout` onto ours.
fn canonicalise(
    raw: Raw,
    layout: Layout,
    epsilon: Option<f64>,
) -> Result<(Raw, Option<ObsNorm>), WeightsError> {
    match layout {
        Layout::Pachs | Layout::Cleanrl => Ok((raw, None)),
        Layout::Maniskill => canonicalise_maniskill(raw, epsilon),
    }
}

/// Loads a model from safetensors `bytes` in `layout`. With a `card`, the tensors must agree
/// with it; without one, the shapes are inferred (the log-std bounds default to [-5, 2]).
/// An observation normalisation in the file (ManiSkill's `obs_rms`) is refused here: use
/// [`load_checkpoint`], which returns it.
pub fn load_from_bytes(
    bytes: &[u8],
    layout: Layout,
    card: Option<&ModelCard>,
    device: &Device,
) -> Result<(SacModel, SacConfig), WeightsError> {
    let (raw, norm) = canonicalise(parse_safetensors(bytes)?, layout, None)?;
    if norm.is_some() {
        return Err(WeightsError::Unsupported(
            "the file carries an observation normalisation: load it with load_checkpoint".into(),
        ));
    }
    build(raw, card, device)
}

/// Loads a checkpoint file, safetensors or PyTorch (told apart by content, see [`sniff`]), in
/// `layout`, checked against `card` when given. Where both the file and the card carry an
/// observation normalisation, they must agree (within 1e-5).
pub fn load_checkpoint(
    path: &Path,
    layout: Layout,
    card: Option<&ModelCard>,
    device: &Device,
) -> Result<Checkpoint, WeightsError> {
    let io = |e: std::io::Error| WeightsError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let mut head = Vec::with_capacity(512);
    {
        use std::io::Read;
        std::fs::File::open(path)
            .map_err(io)?
            .take(512)
            .read_to_end(&mut head)
            .map_err(io)?;
    }
    let format = sniff(&head).ok_or_else(|| {
        WeightsError::Malformed(format!(
            "{} is neither a safetensors file nor a PyTorch checkpoint",
            path.display()
        ))
    })?;
    let (raw, epsilon) = match format {
        Format::Safetensors => (parse_safetensors(&std::fs::read(path).map_err(io)?)?, None),
        Format::Pytorch => parse_pytorch(path)?,
    };
    let (raw, obs_norm) = canonicalise(raw, layout, epsilon)?;
    if let (Some(file), Some(card_norm)) = (&obs_norm, card.and_then(|c| c.obs_norm.as_ref())) {
        let close = |a: &[f32], b: &[f32]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5)
        };
        if !close(&file.mean, &card_norm.mean) || !close(&file.std, &card_norm.std) {
            return Err(WeightsError::Card(
                "obs_norm disagrees with the checkpoint's obs_rms".into(),
            ));
        }
    }
    if let Some(n) = &obs_norm {
        if !n.std.iter().all(|s| *s > 0.0 && s.is_finite()) {
            return Err(WeightsError::Malformed(
                "obs_rms gives a non-positive standard deviation".into(),
            ));
        }
    }
    let (model, cfg) = build(raw, card, device)?;
    if let Some(n) = &obs_norm {
        if n.mean.len() != cfg.obs_dim {
            return Err(WeightsError::Shape {
                key: "obs_rms.mean".into(),
                found: vec![n.mean.len()],
                expected: format!("[{}] (the observation size)", cfg.obs_dim),
            });
        }
    }
    Ok(Checkpoint {
        model,
        cfg,
        obs_norm,
        format,
    })
}

/// Builds the model from tensors in our key layout.
fn build(
    raw: Raw,
    card: Option<&ModelCard>,
    device: &Device,
) -> Result<(SacModel, SacConfig), WeightsError> {
    let mut t = Tensors::new(raw);
    // Shapes from the tensors.
    let actor_hidden = hidden_sizes(&t, actor_layer, false);
    let critic_hidden = hidden_sizes(&t, |i| q_layer("qf1", i), true);
    let first = t.shape_of(&format!("{}.weight", actor_layer(0)))?;
    let obs_dim = first.get(1).copied().unwrap_or(0);
    let act_dim = t
        .shape_of("actor.fc_mean.weight")?
        .first()
        .copied()
        .unwrap_or(0);
    let critic_layer_norm = t.has(&format!("{}.weight", q_norm("qf1", 0)));
    let inferred = SacConfig {
        obs_dim,
        act_dim,
        actor_hidden,
        critic_hidden,
        critic_layer_norm,
        ..SacConfig::default()
    };
    let cfg = match card {
        Some(c) => {
            c.check()?;
            let s = &c.sac;
            let disagree = |what: &str, card: String, tensors: String| {
                Err(WeightsError::Card(format!(
                    "{what}: the card says {card}, the tensors say {tensors}"
                )))
            };
            if s.obs_dim != inferred.obs_dim {
                return disagree(
                    "obs_dim",
                    s.obs_dim.to_string(),
                    inferred.obs_dim.to_string(),
                );
            }
            if s.act_dim != inferred.act_dim {
                return disagree(
                    "act_dim",
                    s.act_dim.to_string(),
                    inferred.act_dim.to_string(),
                );
            }
            if s.actor_hidden != inferred.actor_hidden {
                return disagree(
                    "actor_hidden",
                    format!("{:?}", s.actor_hidden),
                    format!("{:?}", inferred.actor_hidden),
                );
            }
            if s.critic_hidden != inferred.critic_hidden {
                return disagree(
                    "critic_hidden",
                    format!("{:?}", s.critic_hidden),
                    format!("{:?}", inferred.critic_hidden),
                );
            }
            if s.critic_layer_norm != inferred.critic_layer_norm {
                return disagree(
                    "critic_layer_norm",
                    s.critic_layer_norm.to_string(),
                    inferred.critic_layer_norm.to_string(),
                );
            }
            s.clone()
        }
        None => inferred,
    };
    if cfg.obs_dim == 0 || cfg.act_dim == 0 || cfg.critic_hidden.is_empty() {
        return Err(WeightsError::Malformed(
            "no usable actor/critic layers found (wrong --layout?)".into(),
        ));
    }
    let mut hidden = Vec::new();
    let mut d = cfg.obs_dim;
    for (i, &h) in cfg.actor_hidden.iter().enumerate() {
        hidden.push(t.linear(&actor_layer(i), d, Some(h), &device.clone())?);
        d = h;
    }
    let actor = Actor {
        hidden,
        mean: t.linear("actor.fc_mean", d, Some(cfg.act_dim), device)?,
        log_std: t.linear("actor.fc_logstd", d, Some(cfg.act_dim), device)?,
        action_scale: t.vector("actor.action_scale", cfg.act_dim, device)?,
        action_bias: t.vector("actor.action_bias", cfg.act_dim, device)?,
    };
    let qf1 = load_qnet(&mut t, "qf1", &cfg, device)?;
    let qf2 = load_qnet(&mut t, "qf2", &cfg, device)?;
    let extra: Vec<String> = t
        .map
        .keys()
        .filter(|k| !t.used.contains(*k))
        .cloned()
        .collect();
    if !extra.is_empty() {
        return Err(WeightsError::Extra(extra));
    }
    Ok((SacModel { actor, qf1, qf2 }, cfg))
}

/// Loads `path` (safetensors or PyTorch) in `layout`, checked against `card` when given. A
/// file that carries its own observation normalisation is refused here (it would be lost):
/// use [`load_checkpoint`].
pub fn load(
    path: &Path,
    layout: Layout,
    card: Option<&ModelCard>,
    device: &Device,
) -> Result<(SacModel, SacConfig), WeightsError> {
    let c = load_checkpoint(path, layout, card, device)?;
    if c.obs_norm.is_some() && card.and_then(|c| c.obs_norm.as_ref()).is_none() {
        return Err(WeightsError::Unsupported(
            "the file carries an observation normalisation (obs_rms): load it with \
             load_checkpoint, which returns it"
                .into(),
        ));
    }
    Ok((c.model, c.cfg))
}

fn linear_tensors(out: &mut Vec<(String, Vec<usize>, Vec<u8>)>, key: &str, l: &Linear) {
    let w = super::sac::to_vec(l.weight.val());
    let [input, o] = l.weight.val().dims();
    let mut pt = vec![0.0f32; input * o];
    for i in 0..input {
        for j in 0..o {
            pt[j * input + i] = w[i * o + j];
        }
    }
    out.push((
        format!("{key}.weight"),
        vec![o, input],
        pt.iter().flat_map(|v| v.to_le_bytes()).collect(),
    ));
    let b = l
        .bias
        .as_ref()
        .map(|b| super::sac::to_vec(b.val()))
        .unwrap_or_else(|| vec![0.0; o]);
    out.push((
        format!("{key}.bias"),
        vec![o],
        b.iter().flat_map(|v| v.to_le_bytes()).collect(),
    ));
}

fn vector_tensor(out: &mut Vec<(String, Vec<usize>, Vec<u8>)>, key: &str, v: &Param<Tensor<1>>) {
    let v = super::sac::to_vec(v.val());
    out.push((
        key.to_string(),
        vec![v.len()],
        v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    ));
}

/// A model of shapes `cfg` initialised from `seed` alone, as Burn's `Linear` initialises
/// (weights and biases uniform in `±1/sqrt(fan_in)`; LayerNorm 1 and 0; action scale 1, bias 0)
/// but from our own generator: Burn's initialiser RNG is process-global, so two models created
/// on different threads at once would otherwise interleave its draws.
pub fn seeded_model(cfg: &SacConfig, device: &Device, seed: u64) -> SacModel {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_1417);
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    let bytes = |v: Vec<f32>| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let mut linear = |tensors: &mut Vec<(String, Vec<usize>, Vec<u8>)>,
                      key: String,
                      fan_in: usize,
                      fan_out: usize| {
        let k = (1.0 / fan_in as f64).sqrt() as f32;
        let w: Vec<f32> = (0..fan_in * fan_out)
            .map(|_| rng.random_range(-k..=k))
            .collect();
        let b: Vec<f32> = (0..fan_out).map(|_| rng.random_range(-k..=k)).collect();
        tensors.push((format!("{key}.weight"), vec![fan_out, fan_in], bytes(w)));
        tensors.push((format!("{key}.bias"), vec![fan_out], bytes(b)));
    };
    let mut d = cfg.obs_dim;
    for (i, h) in cfg.actor_hidden.iter().enumerate() {
        linear(&mut tensors, format!("actor.fc{}", i + 1), d, *h);
        d = *h;
    }
    linear(&mut tensors, "actor.fc_mean".into(), d, cfg.act_dim);
    linear(&mut tensors, "actor.fc_logstd".into(), d, cfg.act_dim);
    tensors.push((
        "actor.action_scale".into(),
        vec![cfg.act_dim],
        bytes(vec![1.0; cfg.act_dim]),
    ));
    tensors.push((
        "actor.action_bias".into(),
        vec![cfg.act_dim],
        bytes(vec![0.0; cfg.act_dim]),
    ));
    for q in ["qf1", "qf2"] {
        let mut d = cfg.obs_dim + cfg.act_dim;
        for (i, h) in cfg.critic_hidden.iter().enumerate() {
            linear(&mut tensors, format!("{q}.fc{}", i + 1), d, *h);
            if cfg.critic_layer_norm {
                tensors.push((
                    format!("{q}.ln{}.weight", i + 1),
                    vec![*h],
                    bytes(vec![1.0; *h]),
                ));
                tensors.push((
                    format!("{q}.ln{}.bias", i + 1),
                    vec![*h],
                    bytes(vec![0.0; *h]),
                ));
            }
            d = *h;
        }
        linear(
            &mut tensors,
            format!("{q}.fc{}", cfg.critic_hidden.len() + 1),
            d,
            1,
        );
    }
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(k, s, b)| {
            (
                k.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).expect("consistent view"),
            )
        })
        .collect();
    let file = safetensors::tensor::serialize(views, None).expect("serialisable tensors");
    let (model, loaded) = load_from_bytes(&file, Layout::Pachs, None, device)
        .expect("a seeded model has the layout the loader reads");
    debug_assert_eq!(loaded.critic_layer_norm, cfg.critic_layer_norm);
    model
}

/// Serialises `model` in our layout (safetensors bytes).
pub fn to_bytes(model: &SacModel) -> Vec<u8> {
    let mut tensors = Vec::new();
    for (i, l) in model.actor.hidden.iter().enumerate() {
        linear_tensors(&mut tensors, &format!("actor.fc{}", i + 1), l);
    }
    linear_tensors(&mut tensors, "actor.fc_mean", &model.actor.mean);
    linear_tensors(&mut tensors, "actor.fc_logstd", &model.actor.log_std);
    vector_tensor(
        &mut tensors,
        "actor.action_scale",
        &model.actor.action_scale,
    );
    vector_tensor(&mut tensors, "actor.action_bias", &model.actor.action_bias);
    for (q, net) in [("qf1", &model.qf1), ("qf2", &model.qf2)] {
        for (i, l) in net.hidden.iter().enumerate() {
            linear_tensors(&mut tensors, &format!("{q}.fc{}", i + 1), l);
        }
        for (i, n) in net.norms.iter().enumerate() {
            vector_tensor(&mut tensors, &format!("{q}.ln{}.weight", i + 1), &n.gamma);
            if let Some(b) = &n.beta {
                vector_tensor(&mut tensors, &format!("{q}.ln{}.bias", i + 1), b);
            }
        }
        linear_tensors(
            &mut tensors,
            &format!("{q}.fc{}", net.hidden.len() + 1),
            &net.out,
        );
    }
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(k, s, b)| {
            (
                k.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).expect("consistent view"),
            )
        })
        .collect();
    safetensors::tensor::serialize(views, None).expect("serialisable tensors")
}

/// Saves `model` in our layout to `path` (overwriting).
pub fn save(model: &SacModel, path: &Path) -> Result<(), WeightsError> {
    std::fs::write(path, to_bytes(model)).map_err(|e| WeightsError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}
