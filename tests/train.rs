//! The SAC trainer: a short run on the toy domain must learn, runs are reproducible and
//! resumable, and bad configs are refused.

use crate::common::Scratch;
use burn::tensor::Device;
use pachs::policy::backend::SelectedDevice;
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::{SacConfig, SacModel};
use pachs::policy::weights::{ModelCard, Potential, PotentialTerm};
use pachs::train::learner::{Learner, SacHyper};
use pachs::train::replay::{ReplayBuffer, Transition};
use pachs::train::tasks::{Task, ToyTask};
use pachs::train::{self, eval, TrainConfig, TrainError, TrainOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

fn tmp(name: &str) -> Scratch {
    Scratch::new("pachs-train", name)
}

fn opts(out: PathBuf, resume: bool) -> TrainOptions {
    TrainOptions {
        out,
        name: "toy".into(),
        resume,
        progress: None,
        device: Device::flex(),
        device_name: "cpu (flex)".into(),
        provenance: Default::default(),
    }
}

/// A progress display that writes down what it is told.
#[derive(Debug, Default)]
struct Recorder(std::sync::Mutex<Vec<String>>);

impl Recorder {
    fn push(&self, e: String) {
        self.0.lock().unwrap().push(e);
    }
}

impl train::TrainProgress for Recorder {
    fn start(&self, total: u64, label: &str, position: u64) {
        self.push(format!("start {total} {label} {position}"));
    }
    fn set_position(&self, position: u64) {
        self.push(format!("at {position}"));
    }
    fn set_message(&self, message: &str) {
        self.push(format!("msg {message}"));
    }
    fn println(&self, line: &str) {
        self.push(format!("line {line}"));
    }
    fn finish(&self) {
        self.push("finish".into());
    }
}

fn cpu() -> SelectedDevice {
    SelectedDevice {
        device: Device::flex(),
        name: "cpu (flex)",
    }
}

#[test]
fn a_few_hundred_updates_lower_the_td_error_on_held_out_transitions() {
    let cfg = TrainConfig::for_task("toy").unwrap();
    let data = train::random_transitions(&ToyTask, &cfg, 4000, 11);
    let held_out = train::random_transitions(&ToyTask, &cfg, 512, 12)
        .sample(512, &mut ChaCha8Rng::seed_from_u64(3));
    let sac = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        ..SacConfig::default()
    };
    let mut learner = Learner::new(
        sac,
        SacHyper {
            batch_size: 64,
            ..SacHyper::default()
        },
        &Device::flex(),
        5,
    );
    let before = learner.td_error(&held_out);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..400 {
        let info = learner.update(&data.sample(64, &mut rng));
        assert!(info.q_loss.is_finite() && info.actor_loss.is_finite());
    }
    let after = learner.td_error(&held_out);
    assert!(
        after < 0.5 * before,
        "TD error on held-out transitions went from {before} to {after}"
    );
    assert_eq!(learner.updates(), 400);
    // The temperature moved towards the target entropy (it starts at 0.2).
    assert!((learner.alpha() - 0.2).abs() > 1e-3);
}

#[test]
fn a_short_toy_run_raises_the_single_rollout_success_rate() {
    let cfg = TrainConfig::for_task("toy").unwrap();
    let test = ToyTask.test_set(cfg.eval_episodes);
    // The untrained model, as the trainer initialises it.
    let sac = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: cfg.actor_hidden.clone(),
        critic_hidden: cfg.critic_hidden.clone(),
        ..SacConfig::default()
    };
    let fresh = Learner::new(sac.clone(), cfg.sac.clone(), &Device::flex(), cfg.seed).snapshot();
    let card = ModelCard {
        domain: "toy".into(),
        observation_layout: "toy".into(),
        observation_version: 1,
        sac: sac.clone(),
        q_sign: pachs::policy::weights::QSign::NegatedCost,
        q_scale: 1.0,
        obs_norm: ToyTask.obs_norm(),
        potential: ToyTask.potential(),
        search: None,
        provenance: Default::default(),
    };
    let before = eval::evaluate(
        &test,
        NetworkProposer::new(fresh, sac, Some(&card), cpu()),
        cfg.max_episode_steps,
    );

    let out = tmp("learns");
    let seen = std::sync::Arc::new(Recorder::default());
    let mut o = opts(out.clone(), false);
    o.progress = Some(seen.clone());
    let summary = train::train(&ToyTask, &cfg, &o).unwrap();
    let after = summary.eval.clone().unwrap();
    assert!(
        after.success_rate >= before.success_rate + 0.2,
        "single-rollout success {} before training, {} after",
        before.success_rate,
        after.success_rate
    );
    // The critic ranks states by their realised cost-to-go.
    assert!(after.spearman.unwrap() > 0.5, "{after:?}");
    // The run wrote what it says: weights with a card that loads, the log and the plot.
    assert_eq!(summary.steps, cfg.total_steps);
    let card = ModelCard::load(&out.join("toy.json")).unwrap();
    assert_eq!(card.domain, "toy");
    assert_eq!(card.provenance["steps"], serde_json::json!(cfg.total_steps));
    let log = train::curves::read_csv(&out.join("toy_log.csv")).unwrap();
    assert_eq!(log.len(), summary.log.len());
    assert!(log.len() >= 5);
    // The library draws no curves (the command line does, from the log: cli/tests/cli.rs).
    assert!(!out.join("toy_curves.svg").exists());
    // The progress display heard the run: started at 0 of the total, moved forward to the
    // end, told of each log interval, finished once.
    let events = seen.0.lock().unwrap().clone();
    assert_eq!(
        events.first(),
        Some(&format!("start {} toy 0", cfg.total_steps))
    );
    assert_eq!(events.last().map(String::as_str), Some("finish"));
    let positions: Vec<u64> = events
        .iter()
        .filter_map(|e| e.strip_prefix("at ")?.parse().ok())
        .collect();
    assert!(
        positions.windows(2).all(|w| w[0] <= w[1]),
        "positions move forward"
    );
    assert_eq!(positions.last(), Some(&cfg.total_steps));
    assert!(
        events.iter().filter(|e| e.starts_with("msg ")).count() >= 4,
        "{events:?}"
    );
    // The evaluation command's function agrees with the trainer's own evaluation.
    let p = NetworkProposer::load(
        &out.join("toy.safetensors"),
        pachs::policy::weights::Layout::Pachs,
        pachs::policy::backend::BackendChoice::Cpu,
    )
    .unwrap();
    let again = eval::evaluate(&test, p, cfg.max_episode_steps);
    assert_eq!(again.successes, after.successes);
}

#[test]
fn runs_are_reproducible_and_resumable() {
    let cfg = TrainConfig {
        total_steps: 1200,
        learning_starts: 400,
        log_every: 200,
        checkpoint_every: 600,
        eval_episodes: 0,
        ..TrainConfig::for_task("toy").unwrap()
    };
    let (a, b) = (tmp("repro-a"), tmp("repro-b"));
    let sa = train::train(&ToyTask, &cfg, &opts(a.clone(), false)).unwrap();
    train::train(&ToyTask, &cfg, &opts(b.clone(), false)).unwrap();
    let read = |d: &PathBuf| std::fs::read(d.join("toy.safetensors")).unwrap();
    assert_eq!(read(&a), read(&b), "same seed, same weights");

    // Resume: a finished run continues to a longer one; a config that changes the learning is
    // refused, and so is a total the checkpoint has already reached.
    let other = TrainConfig {
        total_steps: 1800,
        updates_per_step: 0.5,
        ..cfg.clone()
    };
    match train::train(&ToyTask, &other, &opts(a.clone(), true)) {
        Err(TrainError::Config(m)) => assert!(m.contains("different config"), "{m}"),
        other => panic!("expected a config error, got {other:?}"),
    }
    match train::train(&ToyTask, &cfg, &opts(a.clone(), true)) {
        Err(TrainError::Config(m)) => assert!(m.contains("larger total_steps"), "{m}"),
        other => panic!("expected a config error, got {other:?}"),
    }
    let longer = TrainConfig {
        total_steps: 1800,
        ..cfg.clone()
    };
    let s = train::train(&ToyTask, &longer, &opts(a.clone(), true)).unwrap();
    assert_eq!(s.steps, 1800);
    assert!(s.updates > sa.updates, "{} then {}", sa.updates, s.updates);
    let log = train::curves::read_csv(&a.join("toy_log.csv")).unwrap();
    assert_eq!(log.last().unwrap().step, 1800);
    assert!(log.windows(2).all(|w| w[0].step < w[1].step));
    // An interrupted run (checkpoint at 600 of 1200) resumes to the end.
    let c = tmp("resume");
    let half = TrainConfig {
        total_steps: 600,
        ..cfg.clone()
    };
    train::train(&ToyTask, &half, &opts(c.clone(), false)).unwrap();
    let s = train::train(&ToyTask, &cfg, &opts(c.clone(), true)).unwrap();
    assert_eq!(s.steps, 1200);
    assert_eq!(
        s.updates, sa.updates,
        "updates continue from the checkpoint's count"
    );
    let log = train::curves::read_csv(&c.join("toy_log.csv")).unwrap();
    assert_eq!(log.first().unwrap().step, 200);
    assert_eq!(log.last().unwrap().step, 1200);
    assert!(
        log.windows(2).all(|w| w[0].step < w[1].step),
        "the log continues in order"
    );
}

#[test]
fn bad_training_configs_are_refused_before_anything_is_written() {
    let base = TrainConfig::for_task("toy").unwrap();
    let cases: Vec<(TrainConfig, &str)> = vec![
        (
            TrainConfig {
                total_steps: 0,
                ..base.clone()
            },
            "total_steps",
        ),
        (
            TrainConfig {
                num_envs: 0,
                ..base.clone()
            },
            "num_envs",
        ),
        (
            TrainConfig {
                buffer_size: 10,
                ..base.clone()
            },
            "buffer_size",
        ),
        (
            TrainConfig {
                reward_scale: f32::NAN,
                ..base.clone()
            },
            "reward_scale",
        ),
        (
            TrainConfig {
                updates_per_step: -1.0,
                ..base.clone()
            },
            "updates_per_step",
        ),
        (
            TrainConfig {
                actor_hidden: vec![],
                ..base.clone()
            },
            "hidden",
        ),
        (
            TrainConfig {
                sac: SacHyper {
                    gamma: 1.0,
                    ..base.sac.clone()
                },
                ..base.clone()
            },
            "gamma",
        ),
    ];
    for (cfg, what) in cases {
        let out = tmp("bad");
        match train::train(&ToyTask, &cfg, &opts(out.clone(), false)) {
            Err(TrainError::Config(m)) => assert!(m.contains(what), "{what}: {m}"),
            other => panic!("{what}: expected a config error, got {other:?}"),
        }
        assert_eq!(
            std::fs::read_dir(&out).unwrap().count(),
            0,
            "{what}: nothing written"
        );
    }
    assert!(matches!(
        TrainConfig::for_task("chess"),
        Err(TrainError::Config(_))
    ));
}

#[test]
fn replay_buffer_round_trips_and_rejects_truncated_files() {
    let mut b = ReplayBuffer::new(3, 2, 4);
    for i in 0..6 {
        let v = i as f32;
        b.push(&Transition {
            obs: vec![v, v + 0.1, v + 0.2],
            action: vec![-v, v],
            reward: -v,
            next_obs: vec![v + 1.0; 3],
            terminal: (i % 2) as f32,
        });
    }
    assert_eq!(b.len(), 4);
    // A ring: the two oldest were overwritten.
    assert_eq!(b.get(0).reward, -2.0);
    assert_eq!(b.get(3).reward, -5.0);
    let dir = tmp("replay");
    let p = dir.join("r.bin");
    b.save(&p).unwrap();
    let c = ReplayBuffer::load(&p, 3, 2).unwrap();
    for i in 0..4 {
        assert_eq!(b.get(i), c.get(i));
    }
    assert!(ReplayBuffer::load(&p, 4, 2).is_err(), "dimension mismatch");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
    assert!(ReplayBuffer::load(&p, 3, 2).is_err(), "truncated");
}

#[test]
fn spearman_is_rank_correlation() {
    let x = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert!((eval::spearman(&x, &[10.0, 20.0, 30.0, 40.0, 1e6]).unwrap() - 1.0).abs() < 1e-12);
    assert!((eval::spearman(&x, &[5.0, 4.0, 3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
    // Hand-computed with ties: ranks of y = [1.5, 1.5, 3, 4, 5].
    let r = eval::spearman(&x, &[1.0, 1.0, 2.0, 3.0, 4.0]).unwrap();
    assert!((r - 0.974_679_434_480_896).abs() < 1e-9, "{r}");
    assert_eq!(eval::spearman(&x, &[1.0; 5]), None);
    assert_eq!(eval::spearman(&x[..2], &[1.0, 2.0]), None);
}

#[test]
fn the_proposer_adds_the_shaping_potential_back() {
    let p = Potential {
        terms: vec![
            PotentialTerm::Norm {
                indices: vec![0, 1],
                weight: 2.0,
            },
            PotentialTerm::Angle {
                cos: 2,
                sin: 3,
                weight: 1.0,
            },
            PotentialTerm::NormDiff {
                a: vec![0],
                b: vec![1],
                weight: 0.5,
            },
        ],
    };
    let obs = [3.0f32, 4.0, 0.0, 1.0];
    // -(2 * 5 + pi/2 + 0.5 * 1)
    let expect = -(10.0 + std::f32::consts::FRAC_PI_2 + 0.5);
    assert!((p.phi(&obs) - expect).abs() < 1e-5);
    assert!(p.check(4).is_ok());
    assert!(p.check(3).unwrap_err().to_string().contains("outside"));

    let sac = SacConfig {
        obs_dim: 4,
        act_dim: 2,
        actor_hidden: vec![8],
        critic_hidden: vec![8],
        ..SacConfig::default()
    };
    let model = SacModel::init(&sac, &Device::flex());
    let card = |potential: Option<Potential>| ModelCard {
        domain: "toy".into(),
        observation_layout: "toy".into(),
        observation_version: 1,
        sac: sac.clone(),
        q_sign: pachs::policy::weights::QSign::NegatedCost,
        q_scale: 2.0,
        obs_norm: None,
        potential,
        search: None,
        provenance: Default::default(),
    };
    use pachs::policy::Proposer;
    let mut plain = NetworkProposer::new(model.clone(), sac.clone(), Some(&card(None)), cpu());
    let mut shaped = NetworkProposer::new(model, sac.clone(), Some(&card(Some(p.clone()))), cpu());
    let act = [0.3f32, -0.2];
    let a = plain.q_values(&obs, 1, &act, 1).unwrap()[0];
    let b = shaped.q_values(&obs, 1, &act, 1).unwrap()[0];
    assert!((b - (a - expect)).abs() < 1e-5, "{a} {b}");
    // A card whose potential reads past the observation is refused.
    let mut bad = card(Some(Potential {
        terms: vec![PotentialTerm::Norm {
            indices: vec![9],
            weight: 1.0,
        }],
    }));
    assert!(bad.check().is_err());
    bad.potential = Some(Potential {
        terms: vec![PotentialTerm::Norm {
            indices: vec![0],
            weight: -1.0,
        }],
    });
    assert!(bad.check().is_err());
}

#[cfg(feature = "wgpu")]
#[test]
fn one_sac_update_agrees_on_wgpu_and_cpu() {
    use pachs::policy::backend::{select, BackendChoice};
    use pachs::policy::weights::{self, Layout};
    let sac = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![32],
        critic_hidden: vec![32],
        ..SacConfig::default()
    };
    let gpu = match select(BackendChoice::Wgpu) {
        Ok(g) => g,
        Err(e) if std::env::var("PACHS_REQUIRE_WGPU").is_err() => {
            eprintln!("skipping the wgpu training comparison: {e} (set PACHS_REQUIRE_WGPU=1 to make this a failure)");
            return;
        }
        Err(e) => panic!("no wgpu adapter: {e} (install mesa-vulkan-drivers for lavapipe)"),
    };
    let bytes = weights::to_bytes(&SacModel::init(&sac, &Device::flex()));
    let cfg = TrainConfig::for_task("toy").unwrap();
    let data = train::random_transitions(&ToyTask, &cfg, 256, 21);
    let batch = data.sample(32, &mut ChaCha8Rng::seed_from_u64(2));
    let hp = SacHyper {
        batch_size: 32,
        ..SacHyper::default()
    };
    let run = |device: &Device| {
        let (model, _) =
            weights::load_from_bytes(&bytes, Layout::Pachs, None, &device.clone().autodiff())
                .unwrap();
        let mut l = Learner::from_model(sac.clone(), hp.clone(), device, model, None, 9);
        let info = l.update(&batch);
        (info, weights::to_bytes(&l.snapshot()))
    };
    let (ic, wc) = run(&Device::flex());
    let (ig, wg) = run(&gpu.device);
    assert!(
        (ic.q_loss - ig.q_loss).abs() < 1e-4 * (1.0 + ic.q_loss.abs()),
        "{ic:?} {ig:?}"
    );
    // The actor loss holds `alpha * log pi` of sampled actions, whose tanh Jacobian term
    // (`log(1 - tanh(u)^2 + 1e-6)`, CleanRL's form) amplifies the last bits of the forward
    // pass; lavapipe's autotuned kernels differ from flex's there run to run (one CI run: actor
    // loss 0.53914 against 0.53956, entropy -1.1059 against -1.1080, Q loss within 3e-5). A wrong
    // kernel differs by far more than this bound.
    assert!(
        (ic.actor_loss - ig.actor_loss).abs() < 2e-3 * (1.0 + ic.actor_loss.abs()),
        "{ic:?} {ig:?}"
    );
    // The updated weights agree too.
    let read = |b: &[u8]| {
        weights::load_from_bytes(b, Layout::Pachs, None, &Device::flex())
            .unwrap()
            .0
    };
    let (mc, mg) = (read(&wc), read(&wg));
    let obs: Vec<f32> = (0..6).map(|i| (i as f32 * 0.3).sin()).collect();
    let a = mc.inspect(&sac, &Device::flex(), &obs, None);
    let b = mg.inspect(&sac, &Device::flex(), &obs, None);
    // One Adam step moves every weight by about the learning rate whatever the gradient's size,
    // so a gradient entry near zero that differs in sign moves by up to 2 x 3e-4.
    for (x, y) in a.mean_action.iter().zip(&b.mean_action) {
        assert!((x - y).abs() < 1e-3, "{a:?} {b:?}");
    }
    assert!(
        (a.q1 - b.q1).abs() < 1e-4 && (a.q2 - b.q2).abs() < 1e-4,
        "{a:?} {b:?}"
    );
}

#[test]
fn hindsight_relabelling_rewrites_goals_consistently() {
    let plain = TrainConfig::for_task("toy").unwrap();
    let her = TrainConfig {
        her_k: 4,
        ..plain.clone()
    };
    let a = train::random_transitions(&ToyTask, &plain, 3000, 7);
    let b = train::random_transitions(&ToyTask, &her, 3000, 7);
    assert_eq!(a.len(), 3000);
    assert!(
        b.len() > 3000 * 4,
        "relabelled copies of every step: {}",
        b.len()
    );
    let norm = ToyTask.obs_norm().unwrap();
    let raw = |o: &[f32]| -> Vec<f32> {
        o.iter()
            .zip(norm.mean.iter().zip(&norm.std))
            .map(|(v, (m, s))| v * s + m)
            .collect()
    };
    let terminals = |buf: &ReplayBuffer| {
        (0..buf.len())
            .filter(|i| buf.get(*i).terminal == 1.0)
            .count()
    };
    assert!(
        terminals(&b) > 10 * terminals(&a).max(1),
        "relabelled goals are reached far more often: {} vs {}",
        terminals(&b),
        terminals(&a)
    );
    for i in 0..b.len() {
        let t = b.get(i);
        for o in [raw(&t.obs), raw(&t.next_obs)] {
            // goal - position is consistent with the (possibly relabelled) goal.
            assert!(
                (o[4] - (o[2] - o[0])).abs() < 1e-3 && (o[5] - (o[3] - o[1])).abs() < 1e-3,
                "{o:?}"
            );
        }
        if t.terminal == 1.0 {
            let o = raw(&t.next_obs);
            let d = ((o[0] - o[2]).powi(2) + (o[1] - o[3]).powi(2)).sqrt();
            assert!(
                d <= 0.3 + 1e-3,
                "a terminal transition ends at its goal: {d}"
            );
        }
    }
}
