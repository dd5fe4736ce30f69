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
//! `.cleanrl_model` holds the tuple `(actor, qf1, qf2)` instead; it loads directly too: the
//! archive is copied to a temporary file with its pickle's root wrapped in a dict, and the three
//! entries are named `actor.`, `qf1.`, `qf2.`. A pre-1.6 (non-ZIP) tuple file, or a tuple of
//! other than three state dicts, is refused with the conversion to a dict
//! ([`CLEANRL_TUPLE_CONVERSION`]); the two lines of Python that make one safetensors file of it:
//!
//! ```python
//! import torch, safetensors.torch as st
//! a, q1, q2 = torch.load("run.cleanrl_model"); st.save_file({**{"actor."+k: v for k, v in a.items()}, **{"qf1."+k: v for k, v in q1.items()}, **{"qf2."+k: v for k, v in q2.items()}}, "model.safetensors")
//! ```
//!
//! (`scripts/make_pt_fixtures.py` runs both conversions on a real `torch.save` tuple; the
//! tests load the tuple and both results and compare with PyTorch's outputs.)
//!
//! Everything is checked on load, each failure a [`WeightsError`] naming the problem:
//! truncated or malformed files, missing and extra keys, dtypes other than f32/f64 (f16 and
//! bf16 included), shapes that do not chain, NaN or infinite values, and a model card that
//! disagrees with the tensors (or with the file's `obs_rms`).

mod build;
mod card;
mod layout;
mod safetensors;
mod torch;

pub use self::card::{
    CardError, ModelCard, ObsNorm, Potential, PotentialTerm, QSign, SearchDefaults, MODEL_W,
};
pub use self::layout::Layout;
pub use self::safetensors::{save, seeded_model, to_bytes};
pub use self::torch::CLEANRL_TUPLE_CONVERSION;

use self::build::build;
use self::layout::canonicalise;
use self::safetensors::parse_safetensors;
use self::torch::parse_pytorch;

use super::sac::{SacConfig, SacModel};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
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
    /// A checkpoint this loader understands but cannot map onto the SAC model (a tuple it
    /// cannot name, more than two Q networks, a state projection, ...); the message says what to do.
    #[error("unsupported checkpoint: {0}")]
    Unsupported(String),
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
