//! Building the SAC networks from tensors in our key layout, every shape checked (and checked
//! against the model card when there is one).

use super::layout::{actor_layer, q_layer, q_norm};
use super::{ModelCard, Raw, WeightsError};
use crate::policy::sac::{Actor, QNet, SacConfig, SacModel};
use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use std::collections::BTreeSet;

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

/// Builds the model from tensors in our key layout.
pub(super) fn build(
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
