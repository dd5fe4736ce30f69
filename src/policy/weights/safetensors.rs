//! Safetensors files: reading one into tensors by key, and writing a model (or a seeded one)
//! in our layout.

use super::{f32s, f64s_as_f32, insert_checked, load_from_bytes, Layout, Raw, WeightsError};
use crate::policy::sac::{to_vec, SacConfig, SacModel};
use ::safetensors::tensor::{Dtype, SafeTensors, TensorView};
use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor};
use std::path::Path;

/// The tensors of a safetensors file.
pub(super) fn parse_safetensors(bytes: &[u8]) -> Result<Raw, WeightsError> {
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

fn linear_tensors(out: &mut Vec<(String, Vec<usize>, Vec<u8>)>, key: &str, l: &Linear) {
    let w = to_vec(l.weight.val());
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
        .map(|b| to_vec(b.val()))
        .unwrap_or_else(|| vec![0.0; o]);
    out.push((
        format!("{key}.bias"),
        vec![o],
        b.iter().flat_map(|v| v.to_le_bytes()).collect(),
    ));
}

fn vector_tensor(out: &mut Vec<(String, Vec<usize>, Vec<u8>)>, key: &str, v: &Param<Tensor<1>>) {
    let v = to_vec(v.val());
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
