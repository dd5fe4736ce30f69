//! The fused WGSL proposal kernel (`--backend fused`), both layouts (`shaders/propose.wgsl`,
//! cooperative; `shaders/propose_tiled.wgsl`, tiled), against Burn's flex backend, the
//! reference: every layer shape the cards allow (depths, widths that are and are not multiples
//! of the workgroup or of 4, LayerNorm on and off, layers without bias, the shipped models'
//! shapes), on lavapipe in CI. Also: batch invariance, split calls, bad shapes refused at load,
//! NaN observations, the layout's name.
#![cfg(feature = "wgpu")]

use burn::module::Param;
use burn::tensor::{Device, Distribution, Tensor};
use pachs::policy::backend::BackendChoice;
use pachs::policy::fused::{FusedError, FusedNet, Kernel};
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::{noise, SacConfig, SacModel};
use pachs::policy::weights::{Layout, ObsNorm};
use pachs::policy::{ProposeRequest, Proposer};
use std::path::Path;

/// `None` (and a line saying why) where no adapter exists, unless CI asks for one.
fn adapter_or_skip() -> Option<()> {
    match pachs::policy::fused::available() {
        Ok(_) => Some(()),
        Err(e) if std::env::var("PACHS_REQUIRE_WGPU").is_err() => {
            eprintln!("skipping the fused kernel: {e} (set PACHS_REQUIRE_WGPU=1 to fail instead)");
            None
        }
        Err(e) => panic!("no adapter for the fused kernel: {e} (install mesa-vulkan-drivers)"),
    }
}

fn uniform(n: usize, lo: f64, hi: f64) -> Param<Tensor<1>> {
    Param::from_tensor(Tensor::random(
        [n],
        Distribution::Uniform(lo, hi),
        &Device::flex(),
    ))
}

/// A model with Burn's initialisation, LayerNorm scales and shifts and action scale / bias
/// randomised (so that a kernel ignoring them would disagree).
fn model(cfg: &SacConfig) -> SacModel {
    model_with(cfg, false)
}

/// [`model`], and with `bare` no biases at all (hidden layers, heads) and no LayerNorm shifts
/// (the kernels' absent-offset paths).
fn model_with(cfg: &SacConfig, bare: bool) -> SacModel {
    let mut m = SacModel::init(cfg, &Device::flex());
    if bare {
        for l in m.actor.hidden.iter_mut() {
            l.bias = None;
        }
        m.actor.mean.bias = None;
        m.actor.log_std.bias = None;
        for q in [&mut m.qf1, &mut m.qf2] {
            for l in q.hidden.iter_mut() {
                l.bias = None;
            }
            q.out.bias = None;
        }
    }
    for q in [&mut m.qf1, &mut m.qf2] {
        for n in q.norms.iter_mut() {
            let d = n.gamma.val().dims()[0];
            n.gamma = uniform(d, 0.5, 1.5);
            n.beta = (!bare).then(|| uniform(d, -0.3, 0.3));
        }
    }
    m.actor.action_scale = uniform(cfg.act_dim, 0.5, 2.0);
    m.actor.action_bias = uniform(cfg.act_dim, -0.5, 0.5);
    m
}

fn norm(od: usize) -> ObsNorm {
    ObsNorm {
        mean: (0..od).map(|i| 0.1 * (i as f32).sin()).collect(),
        std: (0..od).map(|i| 0.5 + 0.1 * i as f32).collect(),
    }
}

fn normalise(obs: &[f32], n: &ObsNorm) -> Vec<f32> {
    let od = n.mean.len();
    obs.chunks(od)
        .flat_map(|o| {
            o.iter()
                .enumerate()
                .map(|(i, v)| (v - n.mean[i]) / n.std[i])
        })
        .collect()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
        .fold(0.0, f32::max)
}

#[test]
fn the_fused_kernel_matches_flex_on_every_layer_shape() {
    if adapter_or_skip().is_none() {
        return;
    }
    type Shape<'a> = (usize, usize, &'a [usize], &'a [usize], bool, bool);
    let shapes: &[Shape] = &[
        // (obs, act, actor hidden, critic hidden, LayerNorm, no biases / LayerNorm shifts)
        (14, 2, &[256, 256], &[256, 256], true, false), // the shipped PushT model
        (16, 7, &[256, 256], &[256, 256], true, false), // the shipped Panda-Shelf model
        (20, 7, &[256, 256, 256], &[256, 256, 256], false, false), // the card's default
        (6, 2, &[64, 64], &[64, 64], true, false),
        (5, 3, &[37], &[100, 45], false, false), // widths that are not multiples of the workgroup
        (5, 3, &[37], &[45, 30], true, false),   // LayerNorm over widths not multiples of 4
        (7, 2, &[21], &[18, 13], true, true),    // no biases, no LayerNorm shifts
        (9, 1, &[512, 128], &[300], true, false),
        (3, 32, &[64], &[64], false, false), // the widest action the kernel supports
        (4, 2, &[], &[], false, false),      // no hidden layers at all
    ];
    for &(od, ad, ah, ch, ln, bare) in shapes {
        let cfg = SacConfig {
            obs_dim: od,
            act_dim: ad,
            actor_hidden: ah.to_vec(),
            critic_hidden: ch.to_vec(),
            critic_layer_norm: ln,
            ..SacConfig::default()
        };
        let m = model_with(&cfg, bare);
        let n = norm(od);
        // Both layouts, whichever the adapter would pick.
        for kernel in [Kernel::Cooperative, Kernel::Tiled] {
            let mut fused =
                FusedNet::with_kernel(&m, &cfg, Some(&n), Some(kernel)).expect("supported shape");
            assert_eq!(fused.layout().kernel, kernel);
            // 15 pairs: a partial tile of rows.
            for (batch, k) in [(1usize, 16usize), (3, 5), (17, 16)] {
                let obs: Vec<f32> = (0..batch * od)
                    .map(|i| (i as f32 * 0.37).sin() * 1.5)
                    .collect();
                let seeds: Vec<u64> = (0..batch as u64).map(|s| 100 + s).collect();
                for (include_mean, std_scale) in [(true, 1.0f32), (false, 3.0)] {
                    let eps = noise(&seeds, batch, k, ad, include_mean);
                    let (fa, fq) = fused.propose(&obs, batch, k, &eps, std_scale).unwrap();
                    let x = normalise(&obs, &n);
                    let req = ProposeRequest {
                        observations: &x,
                        batch,
                        k,
                        include_mean,
                        seeds: &seeds,
                    };
                    let r = m.propose(&cfg, &Device::flex(), &req, std_scale);
                    let (da, dq) = (max_diff(&fa, &r.actions), max_diff(&fq, &r.q_min));
                    assert!(
                        da <= 1e-4 && dq <= 1e-4,
                        "{kernel:?} {cfg:?} batch {batch}: actions differ by {da}, Q by {dq}"
                    );
                    // Scoring given actions: the critic pass alone.
                    let fq2 = fused.q_min(&obs, batch, &r.actions, k).unwrap();
                    let rq2 = m.q_min(&cfg, &Device::flex(), &x, batch, &r.actions, k);
                    let d2 = max_diff(&fq2, &rq2);
                    assert!(
                        d2 <= 1e-4,
                        "{kernel:?} {cfg:?} batch {batch}: q_values differ by {d2}"
                    );
                }
            }
        }
    }
}

#[test]
fn an_answer_does_not_depend_on_the_rest_of_its_batch() {
    if adapter_or_skip().is_none() {
        return;
    }
    let cfg = SacConfig {
        obs_dim: 14,
        act_dim: 2,
        actor_hidden: vec![256, 256],
        critic_hidden: vec![256, 256],
        critic_layer_norm: true,
        ..SacConfig::default()
    };
    let m = model(&cfg);
    for kernel in [Kernel::Cooperative, Kernel::Tiled] {
        let mut fused = FusedNet::with_kernel(&m, &cfg, Some(&norm(14)), Some(kernel)).unwrap();
        let (k, ad, od) = (8, 2, 14);
        let big = 40;
        let obs: Vec<f32> = (0..big * od).map(|i| (i as f32 * 0.11).cos()).collect();
        let seeds: Vec<u64> = (0..big as u64).collect();
        let eps = noise(&seeds, big, k, ad, true);
        let (all_a, all_q) = fused.propose(&obs, big, k, &eps, 2.0).unwrap();
        // Observation 29 alone, and inside a batch of 5 at another position: bit for bit the same.
        let i = 29;
        let one = fused
            .propose(
                &obs[i * od..(i + 1) * od],
                1,
                k,
                &eps[i * k * ad..(i + 1) * k * ad],
                2.0,
            )
            .unwrap();
        assert_eq!(one.0, all_a[i * k * ad..(i + 1) * k * ad].to_vec());
        assert_eq!(one.1, all_q[i * k..(i + 1) * k].to_vec());
        let lo = 27;
        let five = fused
            .propose(
                &obs[lo * od..(lo + 5) * od],
                5,
                k,
                &eps[lo * k * ad..(lo + 5) * k * ad],
                2.0,
            )
            .unwrap();
        let j = i - lo;
        assert_eq!(
            five.1[j * k..(j + 1) * k].to_vec(),
            all_q[i * k..(i + 1) * k].to_vec()
        );
    }
}

#[test]
fn a_call_larger_than_a_submission_is_split_with_the_same_answers() {
    if adapter_or_skip().is_none() {
        return;
    }
    let cfg = SacConfig {
        obs_dim: 5,
        act_dim: 3,
        actor_hidden: vec![24],
        critic_hidden: vec![20, 12],
        critic_layer_norm: true,
        ..SacConfig::default()
    };
    let m = model(&cfg);
    let n = norm(5);
    let (k, batch) = (6usize, 23usize);
    let obs: Vec<f32> = (0..batch * 5).map(|i| (i as f32 * 0.3).sin()).collect();
    let seeds: Vec<u64> = (0..batch as u64).collect();
    let eps = noise(&seeds, batch, k, 3, true);
    let mut whole = FusedNet::with_kernel(&m, &cfg, Some(&n), Some(Kernel::Tiled)).unwrap();
    let mut split = FusedNet::with_kernel(&m, &cfg, Some(&n), Some(Kernel::Tiled)).unwrap();
    assert!(whole.layout().rows_per_submission.unwrap() >= batch * k);
    // 4 observations x 6 samples per submission: 23 observations go in 6 submissions.
    split.limit_rows_per_submission(25);
    assert_eq!(split.layout().rows_per_submission, Some(24));
    let a = whole.propose(&obs, batch, k, &eps, 2.0).unwrap();
    let b = split.propose(&obs, batch, k, &eps, 2.0).unwrap();
    assert_eq!(a, b);
    let acts = a.0.clone();
    assert_eq!(
        whole.q_min(&obs, batch, &acts, k).unwrap(),
        split.q_min(&obs, batch, &acts, k).unwrap()
    );
    // And against the reference.
    let x = normalise(&obs, &n);
    let req = ProposeRequest {
        observations: &x,
        batch,
        k,
        include_mean: true,
        seeds: &seeds,
    };
    let r = m.propose(&cfg, &Device::flex(), &req, 2.0);
    assert!(max_diff(&b.0, &r.actions) <= 1e-4 && max_diff(&b.1, &r.q_min) <= 1e-4);
    // A submission smaller than one observation's samples is refused, typed (the smallest is
    // one tile of 8 rows), and the net still answers afterwards.
    split.limit_rows_per_submission(1);
    let cap = split.layout().rows_per_submission.unwrap();
    assert!(cap < 16, "{cap}");
    let eps16 = noise(&seeds[..2], 2, 16, 3, true);
    assert!(matches!(
        split.propose(&obs[..10], 2, 16, &eps16, 2.0),
        Err(FusedError::Unsupported(_))
    ));
    assert_eq!(
        split
            .propose(&obs[..10], 2, 1, &eps[..6], 2.0)
            .unwrap()
            .1
            .len(),
        2
    );
}

#[test]
fn shapes_the_kernel_cannot_hold_are_refused_at_load() {
    if adapter_or_skip().is_none() {
        return;
    }
    // A layer wider than any adapter's workgroup memory or textures (the message names it),
    // refused by both layouts before anything is uploaded.
    let wide = SacConfig {
        obs_dim: 4,
        act_dim: 2,
        actor_hidden: vec![140_000],
        critic_hidden: vec![16],
        ..SacConfig::default()
    };
    let wide_model = SacModel::init(&wide, &Device::flex());
    for kernel in [Kernel::Cooperative, Kernel::Tiled] {
        let e = FusedNet::with_kernel(&wide_model, &wide, None, Some(kernel)).unwrap_err();
        assert!(
            matches!(&e, FusedError::Unsupported(m) if m.contains("140000")),
            "{kernel:?}: {e}"
        );
    }
    // Narrow layers, but so many that the tiled layout's weight texture (one row per unit,
    // padded to 4) is taller than any adapter's largest 2-D texture (at most 32768 rows here:
    // 600 layers of 64 units): refused by the tiled layout with the row count it needed.
    let deep = SacConfig {
        obs_dim: 4,
        act_dim: 2,
        actor_hidden: vec![64; 600],
        critic_hidden: vec![16],
        ..SacConfig::default()
    };
    let e = FusedNet::with_kernel(
        &SacModel::init(&deep, &Device::flex()),
        &deep,
        None,
        Some(Kernel::Tiled),
    )
    .unwrap_err();
    assert!(
        matches!(&e, FusedError::Unsupported(m) if m.contains("texture of 38") && m.contains("rows")),
        "{e}"
    );
    // An actor whose mean head has a bias and whose log-std head has none: the tiled layout
    // packs the two heads as one layer and refuses it; the cooperative layout (a bias per
    // layer) runs it.
    let small = SacConfig {
        obs_dim: 4,
        act_dim: 2,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..SacConfig::default()
    };
    let mut mixed = SacModel::init(&small, &Device::flex());
    mixed.actor.log_std.bias = None;
    let e = FusedNet::with_kernel(&mixed, &small, None, Some(Kernel::Tiled)).unwrap_err();
    assert!(
        matches!(&e, FusedError::Unsupported(m) if m.contains("one actor head has a bias")),
        "{e}"
    );
    let mut coop = FusedNet::with_kernel(&mixed, &small, None, Some(Kernel::Cooperative))
        .expect("the cooperative layout takes a bias per layer");
    // ... and answers as flex does (with the mean head's bias and without the log-std one's).
    let (obs, seeds) = ([0.3f32, -0.2, 0.7, 0.1, -0.5, 0.4, 0.0, 0.9], [5u64, 6]);
    let eps = noise(&seeds, 2, 3, 2, false);
    let (fa, fq) = coop.propose(&obs, 2, 3, &eps, 2.0).unwrap();
    let req = ProposeRequest {
        observations: &obs,
        batch: 2,
        k: 3,
        include_mean: false,
        seeds: &seeds,
    };
    let r = mixed.propose(&small, &Device::flex(), &req, 2.0);
    let (da, dq) = (max_diff(&fa, &r.actions), max_diff(&fq, &r.q_min));
    assert!(
        da <= 1e-4 && dq <= 1e-4,
        "actions differ by {da}, Q by {dq}"
    );
    // The layout's name: case does not matter, an unknown one is a typed error of its own.
    assert_eq!(" Tiled".parse::<Kernel>().unwrap(), Kernel::Tiled);
    assert_eq!(
        "cooperative".parse::<Kernel>().unwrap(),
        Kernel::Cooperative
    );
    assert!(matches!(
        "tiles".parse::<Kernel>(),
        Err(FusedError::InvalidOption(m)) if m.contains("tiles")
    ));
    let many_actions = SacConfig {
        obs_dim: 4,
        act_dim: 33,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..SacConfig::default()
    };
    let e = FusedNet::new(
        &SacModel::init(&many_actions, &Device::flex()),
        &many_actions,
        None,
    )
    .unwrap_err();
    assert!(matches!(e, FusedError::Unsupported(_)), "{e}");
    // A normalisation of the wrong length.
    let cfg = SacConfig {
        obs_dim: 4,
        act_dim: 2,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..SacConfig::default()
    };
    let e =
        FusedNet::new(&SacModel::init(&cfg, &Device::flex()), &cfg, Some(&norm(5))).unwrap_err();
    assert!(matches!(e, FusedError::Unsupported(_)), "{e}");
    // Shape errors per call, typed, and the net still answers afterwards.
    let mut f = FusedNet::new(&SacModel::init(&cfg, &Device::flex()), &cfg, None).unwrap();
    assert!(f.propose(&[0.0; 3], 1, 2, &[0.0; 4], 1.0).is_err());
    assert!(f.propose(&[0.0; 4], 1, 2, &[0.0; 4], 1.0).is_ok());
}

#[test]
fn the_shipped_models_propose_the_same_on_fused_and_cpu() {
    if adapter_or_skip().is_none() {
        return;
    }
    for (name, od) in [("pusht", 14usize), ("panda_shelf", 16)] {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("weights/{name}.safetensors"));
        let load = |b| {
            NetworkProposer::load(&path, Layout::Pachs, b)
                .unwrap()
                .with_std_scale(3.0)
                .unwrap()
        };
        let (mut c, mut f) = (load(BackendChoice::Cpu), load(BackendChoice::Fused));
        assert!(f.name().contains("fused"), "{}", f.name());
        assert!(f.fused_layout().is_some() && c.fused_layout().is_none());
        let batch = 6;
        let obs: Vec<f32> = (0..batch * od)
            .map(|i| -0.1 + 0.05 * (i as f32 * 0.7).sin())
            .collect();
        let seeds: Vec<u64> = (0..batch as u64).map(|s| s * 7 + 1).collect();
        let req = ProposeRequest {
            observations: &obs,
            batch,
            k: 16,
            include_mean: true,
            seeds: &seeds,
        };
        let (pc, pf) = (c.propose(&req).unwrap(), f.propose(&req).unwrap());
        assert!(max_diff(&pf.actions, &pc.actions) <= 1e-4, "{name} actions");
        assert!(max_diff(&pf.q, &pc.q) <= 1e-4, "{name} cost-to-go");
        let qc = c.q_values(&obs, batch, &pc.actions, 16).unwrap();
        let qf = f.q_values(&obs, batch, &pc.actions, 16).unwrap();
        assert!(max_diff(&qf, &qc) <= 1e-4, "{name} q_values");
        // NaN observations: the same typed error as the other backends.
        let mut bad = obs.clone();
        bad[3] = f32::NAN;
        let req = ProposeRequest {
            observations: &bad,
            ..req
        };
        assert_eq!(
            std::mem::discriminant(&f.propose(&req).unwrap_err()),
            std::mem::discriminant(&c.propose(&req).unwrap_err())
        );
    }
}

#[test]
fn auto_takes_the_fused_kernel_only_on_a_hardware_adapter() {
    if adapter_or_skip().is_none() {
        return;
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/pusht.safetensors");
    let auto = NetworkProposer::load(&path, Layout::Pachs, BackendChoice::Auto).unwrap();
    let fused = NetworkProposer::load(&path, Layout::Pachs, BackendChoice::Fused).unwrap();
    let layout = fused.fused_layout().unwrap();
    let software = layout.software;
    // The layout follows the adapter (PACHS_FUSED_KERNEL unset): tiled on a software
    // rasterizer, cooperative on a GPU.
    if std::env::var_os("PACHS_FUSED_KERNEL").is_none() {
        let want = if software {
            Kernel::Tiled
        } else {
            Kernel::Cooperative
        };
        assert_eq!(layout.kernel, want);
    }
    // On lavapipe (CI) auto keeps flex, which is far faster there; on a GPU it takes the kernel.
    assert_eq!(auto.fused_layout().is_some(), !software, "{}", auto.name());
    if software {
        assert!(auto.name().contains("cpu"), "{}", auto.name());
    }
}
