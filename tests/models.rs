//! The Burn SAC networks, weights I/O (ours, CleanRL's and ManiSkill's layouts), the model card
//! and the batching dispatcher.

use burn::tensor::Device;
use pachs::policy::backend::{BackendChoice, SelectedDevice};
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::{SacConfig, SacModel};
use pachs::policy::weights::{self, Layout, ModelCard, QSign, WeightsError};
use pachs::policy::{Locked, PolicyError, Proposals, ProposeRequest, Proposer, ProposerHandle};
use rand::{Rng, SeedableRng};
use safetensors::tensor::{Dtype, TensorView};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

fn cpu() -> SelectedDevice {
    SelectedDevice {
        device: Device::flex(),
        name: "cpu (flex)",
    }
}

/// A plain-Rust reference of the networks, in f64, from PyTorch-layout tensors.
struct Reference {
    t: BTreeMap<String, (Vec<usize>, Vec<f64>)>,
}

impl Reference {
    fn linear(&self, key: &str, x: &[f64]) -> Vec<f64> {
        let (s, w) = &self.t[&format!("{key}.weight")];
        let b = &self.t[&format!("{key}.bias")].1;
        (0..s[0])
            .map(|o| b[o] + (0..s[1]).map(|i| w[o * s[1] + i] * x[i]).sum::<f64>())
            .collect()
    }
    fn relu(v: Vec<f64>) -> Vec<f64> {
        v.into_iter().map(|x| x.max(0.0)).collect()
    }
    /// (mean action, log_std, pre-tanh mean)
    fn actor(&self, hidden: &[String], obs: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let mut x = obs.to_vec();
        for h in hidden {
            x = Self::relu(self.linear(h, &x));
        }
        let mean = self.linear("actor.fc_mean", &x);
        let ls: Vec<f64> = self
            .linear("actor.fc_logstd", &x)
            .into_iter()
            .map(|v| -5.0 + 0.5 * 7.0 * (v.tanh() + 1.0))
            .collect();
        let scale = &self.t["actor.action_scale"].1;
        let bias = &self.t["actor.action_bias"].1;
        let act = mean
            .iter()
            .enumerate()
            .map(|(i, m)| m.tanh() * scale[i] + bias[i])
            .collect();
        (act, ls, mean)
    }
    fn q(&self, layers: &[String], obs: &[f64], act: &[f64]) -> f64 {
        let mut x: Vec<f64> = obs.iter().chain(act).copied().collect();
        for (i, l) in layers.iter().enumerate() {
            x = self.linear(l, &x);
            if i + 1 < layers.len() {
                x = Self::relu(x);
            }
        }
        x[0]
    }
}

/// Random PyTorch-layout tensors for an actor with `hidden` and critics with `qhidden`.
fn random_tensors(
    obs: usize,
    act: usize,
    hidden: &[usize],
    qhidden: &[usize],
    actor_key: impl Fn(usize) -> String,
    q_key: impl Fn(&str, usize) -> String,
    seed: u64,
) -> BTreeMap<String, (Vec<usize>, Vec<f64>)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut t = BTreeMap::new();
    let mut add = |key: String, shape: Vec<usize>, rng: &mut rand_chacha::ChaCha8Rng| {
        let n = shape.iter().product();
        t.insert(
            key,
            (
                shape,
                (0..n)
                    .map(|_| rng.random_range(-0.5..0.5))
                    .collect::<Vec<f64>>(),
            ),
        );
    };
    let mut d = obs;
    for (i, &h) in hidden.iter().enumerate() {
        add(format!("{}.weight", actor_key(i)), vec![h, d], &mut rng);
        add(format!("{}.bias", actor_key(i)), vec![h], &mut rng);
        d = h;
    }
    for head in ["actor.fc_mean", "actor.fc_logstd"] {
        add(format!("{head}.weight"), vec![act, d], &mut rng);
        add(format!("{head}.bias"), vec![act], &mut rng);
    }
    add("actor.action_scale".into(), vec![act], &mut rng);
    add("actor.action_bias".into(), vec![act], &mut rng);
    for q in ["qf1", "qf2"] {
        let mut d = obs + act;
        for (i, &h) in qhidden.iter().chain(std::iter::once(&1)).enumerate() {
            add(format!("{}.weight", q_key(q, i)), vec![h, d], &mut rng);
            add(format!("{}.bias", q_key(q, i)), vec![h], &mut rng);
            d = h;
        }
    }
    t.get_mut("actor.action_scale").unwrap().1 = (0..act).map(|i| 0.5 + i as f64).collect();
    t.get_mut("actor.action_bias").unwrap().1 = (0..act).map(|i| 0.1 * i as f64).collect();
    t
}

fn to_safetensors(t: &BTreeMap<String, (Vec<usize>, Vec<f64>)>, dtype: Dtype) -> Vec<u8> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = t
        .iter()
        .map(|(k, (s, v))| {
            let b = match dtype {
                Dtype::F64 => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                Dtype::F16 => v.iter().flat_map(|_| [0u8, 0u8]).collect(),
                _ => v.iter().flat_map(|x| (*x as f32).to_le_bytes()).collect(),
            };
            (k.clone(), s.clone(), b)
        })
        .collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(k, s, b)| (k.clone(), TensorView::new(dtype, s.clone(), b).unwrap()))
        .collect();
    safetensors::tensor::serialize(views, None).unwrap()
}

fn f32_round(t: &BTreeMap<String, (Vec<usize>, Vec<f64>)>) -> Reference {
    Reference {
        t: t.iter()
            .map(|(k, (s, v))| {
                (
                    k.clone(),
                    (s.clone(), v.iter().map(|x| *x as f32 as f64).collect()),
                )
            })
            .collect(),
    }
}

#[test]
fn hand_set_weights_give_hand_computed_outputs() {
    // obs 2, act 1, one hidden layer of 2; critics one hidden layer of 2.
    let mut t = BTreeMap::new();
    let mut put = |k: &str, s: Vec<usize>, v: Vec<f64>| {
        t.insert(k.to_string(), (s, v));
    };
    put("actor.fc1.weight", vec![2, 2], vec![1.0, 0.0, 0.0, -1.0]); // h = relu([o0, -o1])
    put("actor.fc1.bias", vec![2], vec![0.0, 0.0]);
    put("actor.fc_mean.weight", vec![1, 2], vec![0.5, 0.5]);
    put("actor.fc_mean.bias", vec![1], vec![0.0]);
    put("actor.fc_logstd.weight", vec![1, 2], vec![0.0, 0.0]);
    put("actor.fc_logstd.bias", vec![1], vec![0.0]); // tanh(0) = 0 -> log_std = -5 + 3.5 = -1.5
    put("actor.action_scale", vec![1], vec![2.0]);
    put("actor.action_bias", vec![1], vec![0.5]);
    for (q, c) in [("qf1", 1.0), ("qf2", 2.0)] {
        put(
            &format!("{q}.fc1.weight"),
            vec![2, 3],
            vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
        ); // h0 = o0 + o1 + a
        put(&format!("{q}.fc1.bias"), vec![2], vec![0.0, 1.0]); // h1 = 1
        put(&format!("{q}.fc2.weight"), vec![1, 2], vec![c, 1.0]);
        put(&format!("{q}.fc2.bias"), vec![1], vec![0.0]);
    }
    let bytes = to_safetensors(&t, Dtype::F32);
    let (model, cfg) =
        weights::load_from_bytes(&bytes, Layout::Pachs, None, &Device::flex()).unwrap();
    assert_eq!(
        (
            cfg.obs_dim,
            cfg.act_dim,
            cfg.actor_hidden.clone(),
            cfg.critic_hidden.clone()
        ),
        (2, 1, vec![2], vec![2])
    );
    // obs (0.4, -0.6): h = (0.4, 0.6); mean = 0.5; action = tanh(0.5) * 2 + 0.5.
    let ins = model.inspect(&cfg, &Device::flex(), &[0.4, -0.6], Some(&[0.3]));
    let expect = 0.5f64.tanh() * 2.0 + 0.5;
    assert!((ins.mean_action[0] as f64 - expect).abs() < 1e-6, "{ins:?}");
    assert!((ins.log_std[0] + 1.5).abs() < 1e-6);
    // Q at a = 0.3: h0 = relu(0.4 - 0.6 + 0.3) = 0.1, h1 = 1 -> q1 = 0.1 + 1, q2 = 0.2 + 1.
    assert!(
        (ins.q1 - 1.1).abs() < 1e-6 && (ins.q2 - 1.2).abs() < 1e-6,
        "{ins:?}"
    );
    // Through the proposer: the mean first, cost-to-go = -min(Q1, Q2) at the mean action.
    let mut p = NetworkProposer::new(model, cfg, None, cpu());
    let out = p
        .propose(&ProposeRequest {
            observations: &[0.4, -0.6],
            batch: 1,
            k: 3,
            include_mean: true,
            seeds: &[1],
        })
        .unwrap();
    assert!((out.actions[0] as f64 - expect).abs() < 1e-6);
    let h0 = (0.4 - 0.6 + expect).max(0.0);
    assert!((out.q[0] as f64 + (h0 + 1.0)).abs() < 1e-5, "{:?}", out.q);
    // Samples stay inside tanh's range (scale 2, bias 0.5).
    assert!(out.actions.iter().all(|a| *a > -1.5 && *a < 2.5));
}

#[test]
fn cleanrl_and_maniskill_layouts_load_and_match_a_reference() {
    let (obs, act) = (5, 3);
    #[allow(clippy::type_complexity)]
    let layouts: [(
        Layout,
        Box<dyn Fn(usize) -> String>,
        Box<dyn Fn(&str, usize) -> String>,
    ); 2] = [
        (
            Layout::Cleanrl,
            Box::new(|i| format!("actor.fc{}", i + 1)),
            Box::new(|q: &str, i| format!("{q}.fc{}", i + 1)),
        ),
        (
            Layout::Maniskill,
            Box::new(|i| format!("actor.backbone.{}", 2 * i)),
            Box::new(|q: &str, i| format!("{q}.net.{}", 2 * i)),
        ),
    ];
    for (layout, ak, qk) in layouts {
        let t = random_tensors(obs, act, &[16, 16], &[16, 16], &ak, &qk, 5);
        for dtype in [Dtype::F32, Dtype::F64] {
            let bytes = to_safetensors(&t, dtype);
            let (model, cfg) =
                weights::load_from_bytes(&bytes, layout, None, &Device::flex()).unwrap();
            let r = f32_round(&t);
            let hidden: Vec<String> = (0..2).map(&ak).collect();
            let q1: Vec<String> = (0..3).map(|i| qk("qf1", i)).collect();
            let q2: Vec<String> = (0..3).map(|i| qk("qf2", i)).collect();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            for _ in 0..10 {
                let o: Vec<f64> = (0..obs).map(|_| rng.random_range(-1.0..1.0)).collect();
                let a: Vec<f64> = (0..act).map(|_| rng.random_range(-1.0..1.0)).collect();
                let o32: Vec<f32> = o.iter().map(|x| *x as f32).collect();
                let a32: Vec<f32> = a.iter().map(|x| *x as f32).collect();
                let ins = model.inspect(&cfg, &Device::flex(), &o32, Some(&a32));
                let (ref_act, ref_ls, _) = r.actor(&hidden, &o);
                for i in 0..act {
                    assert!(
                        (ins.mean_action[i] as f64 - ref_act[i]).abs() < 1e-4,
                        "{layout:?}"
                    );
                    assert!((ins.log_std[i] as f64 - ref_ls[i]).abs() < 1e-4);
                }
                assert!((ins.q1 as f64 - r.q(&q1, &o, &a)).abs() < 1e-4);
                assert!((ins.q2 as f64 - r.q(&q2, &o, &a)).abs() < 1e-4);
            }
        }
    }
}

#[test]
fn save_then_load_gives_the_same_outputs_and_sampling_is_seeded() {
    let cfg = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        critic_layer_norm: true,
        ..SacConfig::default()
    };
    let model = SacModel::init(&cfg, &Device::flex());
    let dir = crate::common::Scratch::new("pachs-models", "card");
    let path = dir.join("model.safetensors");
    weights::save(&model, &path).unwrap();
    let card = ModelCard {
        domain: "toy".into(),
        observation_layout: "toy".into(),
        observation_version: 1,
        sac: cfg.clone(),
        q_sign: QSign::NegatedCost,
        q_scale: 1.0,
        obs_norm: None,
        potential: None,
        search: None,
        provenance: BTreeMap::new(),
    };
    card.save(&ModelCard::path_for(&path)).unwrap();
    let mut a = NetworkProposer::new(model, cfg.clone(), Some(&card), cpu());
    let mut b = NetworkProposer::load(&path, Layout::Pachs, BackendChoice::Cpu).unwrap();
    assert_eq!(b.config(), &cfg);
    let obs: Vec<f32> = (0..3 * 6).map(|i| (i as f32 * 0.37).sin()).collect();
    let req = ProposeRequest {
        observations: &obs,
        batch: 3,
        k: 4,
        include_mean: true,
        seeds: &[1, 2, 3],
    };
    let (pa, pb) = (a.propose(&req).unwrap(), b.propose(&req).unwrap());
    for (x, y) in pa
        .actions
        .iter()
        .zip(&pb.actions)
        .chain(pa.q.iter().zip(&pb.q))
    {
        assert!((x - y).abs() < 1e-5);
    }
    // Per-observation seeds: observation 1 alone gets the same samples as inside the batch.
    let alone = b
        .propose(&ProposeRequest {
            observations: &obs[6..12],
            batch: 1,
            k: 4,
            include_mean: true,
            seeds: &[2],
        })
        .unwrap();
    for j in 0..4 {
        assert!((alone.action(0, j)[0] - pb.action(1, j)[0]).abs() < 1e-5);
        assert!((alone.q(0, j) - pb.q(1, j)).abs() < 1e-4);
    }
    // Different seeds, different samples; the mean slot is the same.
    let other = b
        .propose(&ProposeRequest {
            observations: &obs[6..12],
            batch: 1,
            k: 4,
            include_mean: true,
            seeds: &[99],
        })
        .unwrap();
    assert_eq!(other.action(0, 0), alone.action(0, 0));
    assert_ne!(other.action(0, 1), alone.action(0, 1));
    // q_values agrees with propose.
    let q = b.q_values(&obs[6..12], 1, &alone.actions, 4).unwrap();
    for (j, qj) in q.iter().enumerate() {
        assert!((qj - alone.q(0, j)).abs() < 1e-4);
    }
}

#[test]
fn bad_weight_files_are_each_a_clear_error() {
    let ak = |i: usize| format!("actor.fc{}", i + 1);
    let qk = |q: &str, i: usize| format!("{q}.fc{}", i + 1);
    let good = random_tensors(4, 2, &[8, 8], &[8, 8], ak, qk, 1);
    let dev = Device::flex();
    let load = |bytes: &[u8]| weights::load_from_bytes(bytes, Layout::Pachs, None, &dev).err();
    assert!(load(&to_safetensors(&good, Dtype::F32)).is_none());
    let bytes = to_safetensors(&good, Dtype::F32);
    assert!(
        matches!(
            load(&bytes[..bytes.len() / 2]),
            Some(WeightsError::Malformed(_))
        ),
        "truncated"
    );
    assert!(matches!(
        load(b"not a safetensors file at all"),
        Some(WeightsError::Malformed(_))
    ));
    assert!(matches!(load(&[]), Some(WeightsError::Malformed(_))));
    assert!(matches!(
        load(&to_safetensors(&good, Dtype::F16)),
        Some(WeightsError::Dtype { .. })
    ));
    let mut t = good.clone();
    t.get_mut("actor.fc2.bias").unwrap().1[3] = f64::NAN;
    assert!(
        matches!(load(&to_safetensors(&t, Dtype::F32)), Some(WeightsError::NonFinite { key, count: 1 }) if key == "actor.fc2.bias")
    );
    let mut t = good.clone();
    t.get_mut("qf2.fc3.weight").unwrap().1[0] = f64::INFINITY;
    assert!(matches!(
        load(&to_safetensors(&t, Dtype::F32)),
        Some(WeightsError::NonFinite { .. })
    ));
    let mut t = good.clone();
    t.remove("actor.action_scale");
    assert!(
        matches!(load(&to_safetensors(&t, Dtype::F32)), Some(WeightsError::Missing(k)) if k == "actor.action_scale")
    );
    let mut t = good.clone();
    t.remove("qf2.fc2.bias");
    assert!(
        matches!(load(&to_safetensors(&t, Dtype::F32)), Some(WeightsError::Missing(k)) if k == "qf2.fc2.bias")
    );
    let mut t = good.clone();
    t.insert("log_alpha".into(), (vec![1], vec![0.0]));
    assert!(
        matches!(load(&to_safetensors(&t, Dtype::F32)), Some(WeightsError::Extra(k)) if k == vec!["log_alpha".to_string()])
    );
    let mut t = good.clone();
    t.insert("actor.fc2.weight".into(), (vec![8, 7], vec![0.1; 56]));
    assert!(
        matches!(load(&to_safetensors(&t, Dtype::F32)), Some(WeightsError::Shape { key, .. }) if key == "actor.fc2.weight")
    );
    let mut t = good.clone();
    t.insert("qf1.fc1.weight".into(), (vec![8, 5], vec![0.1; 40]));
    assert!(
        matches!(load(&to_safetensors(&t, Dtype::F32)), Some(WeightsError::Shape { key, .. }) if key == "qf1.fc1.weight")
    );
    // A ManiSkill file read as ours: nothing usable found.
    assert!(load(&to_safetensors(
        &random_tensors(
            4,
            2,
            &[8],
            &[8],
            |i| format!("actor.backbone.{}", 2 * i),
            |q, i| format!("{q}.net.{}", 2 * i),
            2
        ),
        Dtype::F32
    ))
    .is_some());
    // The card must agree with the tensors.
    let bytes = to_safetensors(&good, Dtype::F32);
    let mut card = ModelCard {
        domain: "toy".into(),
        observation_layout: "toy".into(),
        observation_version: 1,
        sac: SacConfig {
            obs_dim: 4,
            act_dim: 2,
            actor_hidden: vec![8, 8],
            critic_hidden: vec![8, 8],
            ..SacConfig::default()
        },
        q_sign: QSign::NegatedCost,
        q_scale: 1.0,
        obs_norm: None,
        potential: None,
        search: None,
        provenance: BTreeMap::new(),
    };
    assert!(weights::load_from_bytes(&bytes, Layout::Pachs, Some(&card), &dev).is_ok());
    card.sac.obs_dim = 6;
    assert!(
        matches!(weights::load_from_bytes(&bytes, Layout::Pachs, Some(&card), &dev), Err(WeightsError::Card(m)) if m.contains("obs_dim"))
    );
    card.sac.obs_dim = 4;
    card.sac.actor_hidden = vec![8, 8, 8];
    assert!(
        matches!(weights::load_from_bytes(&bytes, Layout::Pachs, Some(&card), &dev), Err(WeightsError::Card(m)) if m.contains("actor_hidden"))
    );
    card.sac.actor_hidden = vec![8, 8];
    card.q_scale = 0.0;
    assert!(matches!(
        weights::load_from_bytes(&bytes, Layout::Pachs, Some(&card), &dev),
        Err(WeightsError::Card(_))
    ));
    // A malformed card file, an unknown layout, a missing file.
    let dir = crate::common::Scratch::new("pachs-models", "badcard");
    std::fs::write(dir.join("m.json"), "{\"domain\": 3}").unwrap();
    assert!(matches!(
        ModelCard::load(&dir.join("m.json")),
        Err(WeightsError::Card(_))
    ));
    assert!(matches!(
        "tensorflow".parse::<Layout>(),
        Err(WeightsError::Layout(_))
    ));
    assert!(matches!(
        weights::load(&dir.join("absent.safetensors"), Layout::Pachs, None, &dev),
        Err(WeightsError::Io { .. })
    ));
}

#[test]
fn a_wrong_observation_length_is_an_error_at_the_boundary() {
    let cfg = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![8],
        critic_hidden: vec![8],
        ..SacConfig::default()
    };
    let p = Locked::new(NetworkProposer::new(
        SacModel::init(&cfg, &Device::flex()),
        cfg.clone(),
        None,
        cpu(),
    ));
    let e = p
        .propose(&ProposeRequest {
            observations: &[0.0; 5],
            batch: 1,
            k: 2,
            include_mean: true,
            seeds: &[0],
        })
        .unwrap_err();
    assert!(matches!(e, PolicyError::Shape(_)));
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || {
        Ok(NetworkProposer::new(
            SacModel::init(&cfg, &Device::flex()),
            cfg,
            None,
            cpu(),
        ))
    })
    .unwrap();
    let e = d
        .propose(&ProposeRequest {
            observations: &[0.0; 7],
            batch: 1,
            k: 2,
            include_mean: true,
            seeds: &[0],
        })
        .unwrap_err();
    assert!(matches!(e, PolicyError::Shape(_)));
    let e = d
        .propose(&ProposeRequest {
            observations: &[f32::NAN; 6],
            batch: 1,
            k: 2,
            include_mean: true,
            seeds: &[0],
        })
        .unwrap_err();
    assert!(
        matches!(e, PolicyError::Shape(_)),
        "NaN observations are refused"
    );
}

/// Answers with numbers that encode the request, and sleeps a little per call so that
/// concurrent requests pile up. Sets `dropped` when its thread ends.
struct Echo {
    calls: usize,
    fail_at: Option<usize>,
    panic_at: Option<usize>,
    dropped: Arc<AtomicBool>,
}

impl Drop for Echo {
    fn drop(&mut self) {
        self.dropped.store(true, Ordering::SeqCst);
    }
}

impl Proposer for Echo {
    fn name(&self) -> &str {
        "echo"
    }
    fn observation_dim(&self) -> usize {
        2
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        self.calls += 1;
        if self.fail_at == Some(self.calls) {
            return Err(PolicyError::Backend("device lost".into()));
        }
        if self.panic_at == Some(self.calls) {
            panic!("kernel exploded");
        }
        std::thread::sleep(Duration::from_millis(2));
        let mut actions = Vec::new();
        let mut q = Vec::new();
        for i in 0..req.batch {
            for j in 0..req.k {
                actions.push(req.observations[i * 2] * 1000.0 + j as f32);
                q.push(req.seeds[i] as f32 + req.observations[i * 2 + 1]);
            }
        }
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: 1,
            actions,
            q,
        })
    }
    fn q_values(
        &mut self,
        _: &[f32],
        b: usize,
        _: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        Ok(vec![7.0; b * n])
    }
}

#[test]
fn the_dispatcher_batches_eight_workers_without_mixing_answers_and_stops_on_drop() {
    let dropped = Arc::new(AtomicBool::new(false));
    let flag = dropped.clone();
    let d = Dispatcher::spawn(
        DispatcherConfig {
            max_batch: 64,
            max_wait_us: 3000,
        },
        move || {
            Ok(Echo {
                calls: 0,
                fail_at: None,
                panic_at: None,
                dropped: flag,
            })
        },
    )
    .unwrap();
    std::thread::scope(|s| {
        for w in 0..8u32 {
            let d = &d;
            s.spawn(move || {
                for r in 0..40u32 {
                    let obs = [w as f32, r as f32 * 0.001];
                    let seed = (w * 1000 + r) as u64;
                    let p = d
                        .propose(&ProposeRequest {
                            observations: &obs,
                            batch: 1,
                            k: 3,
                            include_mean: true,
                            seeds: &[seed],
                        })
                        .unwrap();
                    for j in 0..3 {
                        assert_eq!(
                            p.action(0, j)[0],
                            w as f32 * 1000.0 + j as f32,
                            "worker {w} got someone else's actions"
                        );
                        assert_eq!(p.q(0, j), seed as f32 + r as f32 * 0.001);
                    }
                }
            });
        }
    });
    let st = d.stats();
    assert_eq!(st.requests, 320);
    assert!(st.mean_batch() > 1.0, "mean batch {}", st.mean_batch());
    eprintln!(
        "dispatcher with 8 workers: mean batch {:.2}, histogram {:?}",
        st.mean_batch(),
        st.batch_histogram
    );
    assert_eq!(d.q_values(&[0.0, 0.0], 1, &[0.5], 1).unwrap(), vec![7.0]);
    assert!(!dropped.load(Ordering::SeqCst));
    drop(d);
    assert!(
        dropped.load(Ordering::SeqCst),
        "dropping the dispatcher ends its thread (and drops the proposer)"
    );
}

#[test]
fn proposer_failures_reach_every_waiting_worker() {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || {
        Ok(Echo {
            calls: 0,
            fail_at: Some(2),
            panic_at: Some(4),
            dropped: f,
        })
    })
    .unwrap();
    let req = |x: f32| vec![x, 0.0];
    let call = |obs: &[f32]| {
        d.propose(&ProposeRequest {
            observations: obs,
            batch: 1,
            k: 1,
            include_mean: false,
            seeds: &[0],
        })
    };
    assert!(call(&req(0.0)).is_ok());
    assert!(
        matches!(call(&req(0.0)), Err(PolicyError::Backend(_))),
        "an error is returned, not hung on"
    );
    assert!(
        call(&req(0.0)).is_ok(),
        "an error does not stop the dispatcher"
    );
    assert!(!d.is_broken(), "an error does not break it");
    assert!(
        matches!(call(&req(0.0)), Err(PolicyError::Unavailable(_))),
        "a panic is caught"
    );
    assert!(d.is_broken(), "a panic does, and says so");
    // After a panic every request is refused at once, from every thread.
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| assert!(matches!(call(&req(0.0)), Err(PolicyError::Unavailable(_)))));
        }
    });
    // A proposer that cannot be built is an error from spawn.
    let e = Dispatcher::spawn(DispatcherConfig::default(), || {
        Err::<Echo, _>(PolicyError::Backend("no adapter".into()))
    })
    .err();
    assert!(matches!(e, Some(PolicyError::Backend(_))));
    assert!(Dispatcher::spawn(
        DispatcherConfig {
            max_batch: 0,
            max_wait_us: 0
        },
        || Ok(Echo {
            calls: 0,
            fail_at: None,
            panic_at: None,
            dropped: Arc::new(AtomicBool::new(false))
        })
    )
    .is_err());
}

#[test]
fn pachs_plans_through_the_dispatcher_with_a_network_proposer() {
    use pachs::domain::toy::{ToyConfig, ToyDomain};
    use pachs::domain::SyntheticWork;
    use pachs::search::pachs::{Pachs, PachsConfig};
    use pachs::search::{verify_plan, Budget};
    let cfg = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        ..SacConfig::default()
    };
    let c2 = cfg.clone();
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || {
        Ok(NetworkProposer::new(
            SacModel::init(&c2, &Device::flex()),
            c2,
            None,
            cpu(),
        ))
    })
    .unwrap();
    let domain = ToyDomain::new(ToyConfig {
        work: SyntheticWork { iterations: 20_000 },
        ..ToyConfig::open_field()
    })
    .unwrap();
    let rep = Pachs::new(PachsConfig {
        threads: 8,
        k: 8,
        ..PachsConfig::default()
    })
    .unwrap()
    .plan(&domain, &d, &Budget::edges(3000))
    .unwrap();
    assert!(rep.stats.edges_evaluated > 0);
    if rep.outcome.is_solved() {
        verify_plan(&domain, rep.outcome.plan()).unwrap();
    }
    let st = d.stats();
    assert!(st.requests > 0 && st.submissions > 0);
    // The search's own stats carry the dispatcher's work during the search: one request per
    // proposer call (this dispatcher has no other client).
    let b = rep
        .stats
        .batching
        .as_ref()
        .expect("batching stats in the search's Stats");
    assert_eq!(b.requests, rep.stats.proposer_calls);
    assert_eq!(b.batch_histogram.values().sum::<u64>(), b.submissions);
    assert_eq!(b.requests, st.requests);
    // A second search on the same dispatcher counts only its own requests.
    let rep2 = Pachs::new(PachsConfig {
        threads: 2,
        k: 8,
        ..PachsConfig::default()
    })
    .unwrap()
    .plan(&domain, &d, &Budget::edges(200))
    .unwrap();
    assert_eq!(
        rep2.stats.batching.as_ref().unwrap().requests,
        rep2.stats.proposer_calls
    );
    eprintln!(
        "PACHS, 8 threads, untrained network: {:?}, mean batch {:.2}",
        rep.outcome.status(),
        st.mean_batch()
    );
}

/// The same checkpoint on wgpu (lavapipe on CPU-only machines) and on the CPU backend.
#[cfg(feature = "wgpu")]
#[test]
fn the_same_checkpoint_agrees_on_wgpu_and_cpu() {
    use pachs::policy::backend::select;
    let cfg = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        critic_layer_norm: true,
        ..SacConfig::default()
    };
    let bytes = weights::to_bytes(&SacModel::init(&cfg, &Device::flex()));
    // CI (.ci/run) installs lavapipe and sets PACHS_REQUIRE_WGPU=1: there a missing adapter fails
    // the test. Elsewhere (a laptop without Vulkan) the test says why it did not run.
    let gpu = match select(BackendChoice::Wgpu) {
        Ok(g) => g,
        Err(e) if std::env::var("PACHS_REQUIRE_WGPU").is_err() => {
            eprintln!("skipping the wgpu comparison: {e} (set PACHS_REQUIRE_WGPU=1 to make this a failure)");
            return;
        }
        Err(e) => panic!("no wgpu adapter: {e} (install mesa-vulkan-drivers for lavapipe)"),
    };
    let (mg, cg) = weights::load_from_bytes(&bytes, Layout::Pachs, None, &gpu.device).unwrap();
    let (mc, cc) = weights::load_from_bytes(&bytes, Layout::Pachs, None, &Device::flex()).unwrap();
    let mut g = NetworkProposer::new(mg, cg, None, gpu);
    let mut c = NetworkProposer::new(mc, cc, None, cpu());
    // Two shapes only: every new shape costs seconds of shader compilation on lavapipe.
    for batch in [5usize, 8] {
        let obs: Vec<f32> = (0..batch * 6).map(|i| (i as f32 * 0.61).cos()).collect();
        let seeds: Vec<u64> = (0..batch as u64).collect();
        let req = ProposeRequest {
            observations: &obs,
            batch,
            k: 4,
            include_mean: true,
            seeds: &seeds,
        };
        let (pg, pc) = (g.propose(&req).unwrap(), c.propose(&req).unwrap());
        for (x, y) in pg
            .actions
            .iter()
            .zip(&pc.actions)
            .chain(pg.q.iter().zip(&pc.q))
        {
            assert!((x - y).abs() < 1e-4, "wgpu {x} vs cpu {y}");
        }
    }
}

#[test]
fn the_std_scale_widens_the_samples_and_keeps_the_mean() {
    let cfg = SacConfig {
        obs_dim: 4,
        act_dim: 3,
        actor_hidden: vec![16, 16],
        critic_hidden: vec![16, 16],
        ..SacConfig::default()
    };
    let model = weights::seeded_model(&cfg, &Device::flex(), 3);
    let bytes = weights::to_bytes(&model);
    let load = || weights::load_from_bytes(&bytes, Layout::Pachs, None, &Device::flex()).unwrap();
    let (m1, c1) = load();
    let (m4, c4) = load();
    let mut narrow = NetworkProposer::new(m1, c1, None, cpu());
    let mut wide = NetworkProposer::new(m4, c4, None, cpu())
        .with_std_scale(4.0)
        .unwrap();
    assert_eq!(wide.std_scale(), 4.0);
    let obs = [0.3f32, -0.2, 0.5, 0.1];
    let k = 64;
    let req = ProposeRequest {
        observations: &obs,
        batch: 1,
        k,
        include_mean: true,
        seeds: &[11],
    };
    let (a, b) = (narrow.propose(&req).unwrap(), wide.propose(&req).unwrap());
    // The mean action is the same; the samples around it spread wider (the mean distance of
    // the samples from the mean action).
    assert_eq!(a.action(0, 0), b.action(0, 0));
    let spread = |p: &Proposals| {
        let m = p.action(0, 0).to_vec();
        (1..k)
            .map(|j| {
                p.action(0, j)
                    .iter()
                    .zip(&m)
                    .map(|(x, y)| (x - y).powi(2))
                    .sum::<f32>()
                    .sqrt()
            })
            .sum::<f32>()
            / (k - 1) as f32
    };
    let (sa, sb) = (spread(&a), spread(&b));
    assert!(sb > 1.5 * sa, "spread {sa} at scale 1, {sb} at scale 4");
    // Out-of-range scales are refused, by name.
    for bad in [0.0f32, -1.0, f32::NAN, f32::INFINITY] {
        let (m, c) = load();
        let e = NetworkProposer::new(m, c, None, cpu())
            .with_std_scale(bad)
            .unwrap_err();
        assert!(matches!(e, PolicyError::InvalidOption(_)), "{bad}: {e}");
    }
}
