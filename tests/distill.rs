//! Search-distilled training: demonstration files (format, typed errors, nothing written on a
//! refused save), the behaviour-cloning term, warm starts, distillation rounds during a run, and
//! a resumed run that equals an uninterrupted one bit for bit (networks, target critics, Adam
//! moments, replay and demonstration buffers, environments mid-episode).

use crate::common::Scratch;
use burn::tensor::Device;
use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
use pachs::policy::sac::SacConfig;
use pachs::policy::Locked;
use pachs::search::pachs::{Pachs, PachsConfig};
use pachs::train::demos::{DemoError, Demos};
use pachs::train::learner::{act, Learner, SacHyper};
use pachs::train::replay::Batch;
use pachs::train::tasks::{Task, ToyTask};
use pachs::train::{
    self, CollectConfig, DemoStarts, DistillConfig, TrainConfig, TrainError, TrainOptions,
};
use pachs::Budget;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

fn tmp(name: &str) -> Scratch {
    Scratch::new("pachs-distill", name)
}

fn opts(out: &Path, resume: bool) -> TrainOptions {
    TrainOptions {
        out: out.to_path_buf(),
        name: "toy".into(),
        resume,
        progress: None,
        device: Device::flex(),
        device_name: "cpu (flex)".into(),
        provenance: Default::default(),
    }
}

/// The toy task's demonstrations: PACHS with the hand-made proposer on `n` training instances.
fn toy_demos(n: usize) -> Demos {
    let mut d = Demos::new("toy", ToyTask.observation_layout(), 6, 2, "test");
    let make = |dom: &ToyDomain| {
        Ok(Box::new(Locked::new(ToyProposer::for_domain(dom))) as Box<dyn pachs::ProposerHandle>)
    };
    let r = train::collect_demos(
        &ToyTask,
        train::DemoProposer::PerInstance(&make),
        &CollectConfig {
            pachs: PachsConfig {
                threads: 1,
                ..PachsConfig::default()
            },
            budget_edges: 5_000,
            instances: n,
            seed: 7,
            starts: DemoStarts::Start,
        },
        &mut d,
        None,
    )
    .unwrap();
    assert_eq!(r.instances, n);
    assert_eq!(r.searches, n, "one search per instance from its start");
    assert!(r.solved > 0, "the hand proposer solves open toy instances");
    assert_eq!(r.transitions, d.len());
    d
}

#[test]
fn a_solved_plan_becomes_replayed_demonstration_steps() {
    let dom = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let proposer = Locked::new(ToyProposer::for_domain(&dom));
    let rep = Pachs::new(PachsConfig {
        threads: 1,
        ..PachsConfig::default()
    })
    .unwrap()
    .plan(&dom, &proposer, &Budget::edges(20_000))
    .unwrap();
    assert!(rep.outcome.is_solved());
    let plan = rep.outcome.plan();
    let mut d = Demos::new("toy", ToyTask.observation_layout(), 6, 2, "test");
    assert_eq!(d.push_plan(&dom, plan).unwrap(), plan.steps());
    assert_eq!(d.push_plan(&dom, plan).unwrap(), plan.steps());
    assert_eq!(d.len(), 2 * plan.steps());
    assert_eq!(d.episodes(), 2);
    let n = plan.steps();
    // Only the last step of each plan reaches the goal; observations chain.
    for i in 0..n {
        let (o, a, c, o2, term) = d.step(i);
        assert_eq!(term, i + 1 == n);
        assert_eq!(a, plan.actions[i].as_slice());
        assert!((c as f64 - plan.costs[i]).abs() < 1e-6);
        if i + 1 < n {
            assert_eq!(o2, d.step(i + 1).0);
        }
        assert_eq!(o.len(), 6);
    }
    // A partial (unsolved) plan is refused.
    let mut partial = plan.clone();
    partial.states.pop();
    partial.actions.pop();
    partial.costs.pop();
    assert!(matches!(
        d.push_plan(&dom, &partial),
        Err(DemoError::Shape(_))
    ));
    assert_eq!(d.len(), 2 * n, "a refused plan adds nothing");
}

#[test]
fn demonstration_files_round_trip_and_bad_files_are_typed_errors() {
    let dir = tmp("files");
    let d = toy_demos(4);
    let path = dir.join("toy.demos");
    d.save(&path).unwrap();
    let back = Demos::load(&path).unwrap();
    assert_eq!(back, d);
    back.check_matches("toy", ("toy", 1)).unwrap();
    assert!(matches!(
        back.check_matches("pusht", ("pusht", 2)),
        Err(DemoError::Mismatch { .. })
    ));
    assert!(matches!(
        back.check_matches("toy", ("toy", 2)),
        Err(DemoError::Mismatch { .. })
    ));

    let bytes = std::fs::read(&path).unwrap();
    for cut in [0, 7, 100, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            matches!(Demos::from_bytes(&bytes[..cut]), Err(DemoError::Format(_))),
            "truncated at {cut}"
        );
    }
    assert!(matches!(
        Demos::from_bytes(b"not a safetensors file at all"),
        Err(DemoError::Format(_))
    ));
    // A model file is safetensors but not demonstrations.
    let model = pachs::policy::weights::to_bytes(&pachs::policy::weights::seeded_model(
        &SacConfig {
            obs_dim: 6,
            act_dim: 2,
            actor_hidden: vec![8],
            critic_hidden: vec![8],
            ..SacConfig::default()
        },
        &Device::flex(),
        1,
    ));
    assert!(matches!(
        Demos::from_bytes(&model),
        Err(DemoError::Format(_))
    ));
    assert!(matches!(
        Demos::load(&dir.join("missing.demos")),
        Err(DemoError::Io { .. })
    ));

    // NaN, inconsistent shapes and negative costs are refused before anything is written.
    let mut bad = d.clone();
    bad.next_obs[3] = f32::NAN;
    let nan_path = dir.join("nan.demos");
    assert_eq!(
        bad.save(&nan_path),
        Err(DemoError::NonFinite {
            tensor: "next_obs",
            index: 3
        })
    );
    assert!(!nan_path.exists());
    let mut short = d.clone();
    short.action.pop();
    assert!(matches!(short.save(&nan_path), Err(DemoError::Shape(_))));
    let mut neg = d.clone();
    neg.cost[0] = -1.0;
    assert!(matches!(neg.save(&nan_path), Err(DemoError::Shape(_))));
    assert!(!nan_path.exists());
    assert!(
        std::fs::read_dir(&dir).unwrap().count() == 1,
        "only the good file"
    );
}

/// The behaviour-cloning tests' networks (6-D observations, 2-D actions), 64 random
/// observations and the demonstrated action.
const BC_N: usize = 64;
const BC_TARGET: [f32; 2] = [0.8, -0.6];

fn bc_setup(seed: u64) -> (SacConfig, Vec<f32>) {
    let sac = SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        ..SacConfig::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let obs = (0..BC_N * 6).map(|_| rng.random_range(-1.0..1.0)).collect();
    (sac, obs)
}

/// The learner's mean actions on `obs`.
fn mean_actions(l: &Learner, sac: &SacConfig, obs: &[f32]) -> Vec<f32> {
    act(
        &l.actor_snapshot(),
        sac,
        &Device::flex(),
        obs,
        &mut ChaCha8Rng::seed_from_u64(0),
        true,
    )
}

/// Mean squared distance of 2-D `actions` to [`BC_TARGET`].
fn error_to_target(actions: &[f32]) -> f32 {
    let t = BC_TARGET;
    actions
        .chunks(2)
        .map(|p| (p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2))
        .sum::<f32>()
        / (actions.len() / 2) as f32
}

#[test]
fn the_behaviour_cloning_term_pulls_the_actor_towards_demonstrated_actions() {
    let (sac, obs) = bc_setup(5);
    let (n, target) = (BC_N, BC_TARGET);
    let batch = Batch {
        len: n,
        obs: obs.clone(),
        action: (0..n).flat_map(|_| target).collect(),
        reward: vec![0.0; n],
        next_obs: obs.clone(),
        terminal: vec![0.0; n],
        demo: n,
    };
    let error_after = |bc_weight: f32| {
        let hp = SacHyper {
            batch_size: n,
            actor_lr: 1e-3,
            bc_weight,
            ..SacHyper::default()
        };
        let mut l = Learner::new(sac.clone(), hp, &Device::flex(), 3);
        for _ in 0..150 {
            l.update(&batch);
        }
        error_to_target(&mean_actions(&l, &sac, &obs))
    };
    let (without, with) = (error_after(0.0), error_after(5.0));
    assert!(
        with < 0.25 * without && with < 0.05,
        "squared error to the demonstrated action: {with} with BC, {without} without"
    );
}

#[test]
fn a_behaviour_cloning_only_actor_fits_the_demonstrations_and_skips_batches_without_them() {
    let (sac, obs) = bc_setup(6);
    let (n, target) = (BC_N, BC_TARGET);
    // Rewards that favour the opposite action, so the SAC term pulls away from the demonstrations.
    let batch = |demo: usize| Batch {
        len: n,
        obs: obs.clone(),
        action: (0..n)
            .flat_map(|i| if i < demo { target } else { [-0.8, 0.6] })
            .collect(),
        reward: (0..n).map(|i| if i < demo { -1.0 } else { 1.0 }).collect(),
        next_obs: obs.clone(),
        terminal: vec![1.0; n],
        demo,
    };
    let error_after = |actor_sac_weight: f32| {
        let hp = SacHyper {
            batch_size: n,
            actor_lr: 1e-3,
            bc_weight: 1.0,
            actor_sac_weight,
            ..SacHyper::default()
        };
        let mut l = Learner::new(sac.clone(), hp, &Device::flex(), 3);
        for _ in 0..150 {
            l.update(&batch(n / 4));
        }
        (error_to_target(&mean_actions(&l, &sac, &obs)), l)
    };
    let (with_sac, tuned) = error_after(1.0);
    let (bc_only, mut l) = error_after(0.0);
    // The temperature is tuned with the SAC term and held without it.
    assert_ne!(tuned.alpha(), SacHyper::default().init_alpha);
    assert!((l.alpha() - SacHyper::default().init_alpha).abs() < 1e-6);
    assert!(
        bc_only < 0.5 * with_sac && bc_only < 0.05,
        "squared error to the demonstrated action: {bc_only} BC only, {with_sac} with the SAC term"
    );
    // A minibatch without demonstration rows updates the critics but not a BC-only actor.
    let before = mean_actions(&l, &sac, &obs);
    let q_before = l.td_error(&batch(0));
    l.update(&batch(0));
    assert_eq!(mean_actions(&l, &sac, &obs), before);
    assert_ne!(l.td_error(&batch(0)), q_before);
}

fn distill_cfg() -> TrainConfig {
    TrainConfig {
        total_steps: 1200,
        checkpoint_every: 600,
        eval_episodes: 0,
        her_k: 2,
        log_every: 300,
        sac: SacHyper {
            batch_size: 64,
            bc_weight: 1.0,
            grad_clip: Some(5.0),
            ..SacHyper::default()
        },
        distill: DistillConfig {
            every: 400,
            instances: 3,
            budget_edges: 2_000,
            pachs: PachsConfig {
                threads: 1,
                w: 2.0,
                ..PachsConfig::default()
            },
            std_scale: 2.0,
            ..DistillConfig::default()
        },
        ..TrainConfig::for_task("toy").unwrap()
    }
}

#[test]
fn a_resumed_run_with_demonstrations_and_distillation_equals_an_uninterrupted_one() {
    let dir = tmp("resume");
    let demo_path = dir.join("hand.demos");
    toy_demos(6).save(&demo_path).unwrap();
    let cfg = TrainConfig {
        demos: vec![demo_path.clone()],
        ..distill_cfg()
    };

    let a = dir.join("a");
    let sa = train::train(&ToyTask, &cfg, &opts(&a, false)).unwrap();
    assert_eq!(sa.steps, 1200);
    // Distillation every 400 steps, the first round once learning has started (step 500), each
    // row logged.
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(a.join("toy_distill.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        rows.iter()
            .map(|r| r["step"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        vec![500, 800, 1200]
    );
    assert!(rows[0]["demo_buffer"].as_u64().unwrap() > 0);
    let ck = a.join("toy.checkpoint");
    for f in [
        "param_ids.json",
        "opt_actor.bpk",
        "opt_qf1.bpk",
        "opt_qf2.bpk",
        "demos.bin",
    ] {
        assert!(ck.join(f).exists(), "checkpoint has {f}");
    }
    // The card carries the search settings the model was distilled with.
    let card = pachs::policy::weights::ModelCard::load(&a.join("toy.json")).unwrap();
    let search = card.search.expect("search defaults in the card");
    assert_eq!(search.std_scale, 2.0);
    assert_eq!(search.w, Some(2.0));

    // Interrupted at 600 (its checkpoint), resumed to 1200.
    let b = dir.join("b");
    let half = TrainConfig {
        total_steps: 600,
        ..cfg.clone()
    };
    train::train(&ToyTask, &half, &opts(&b, false)).unwrap();
    let sb = train::train(&ToyTask, &cfg, &opts(&b, true)).unwrap();
    assert_eq!(
        (sb.steps, sb.updates, sb.episodes),
        (sa.steps, sa.updates, sa.episodes)
    );
    for f in ["toy.safetensors", "toy.checkpoint/target.safetensors"] {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{f} differs between the resumed and the uninterrupted run"
        );
    }
    assert_eq!(
        Demos::load(&a.join("toy_distilled.demos")).unwrap(),
        Demos::load(&b.join("toy_distilled.demos")).unwrap()
    );
    let ta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ck.join("trainer.json")).unwrap()).unwrap();
    let tb: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(b.join("toy.checkpoint/trainer.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(ta["learner"], tb["learner"]);
    assert_eq!(ta["envs"], tb["envs"]);
    // The count of demonstration-file transitions survives the resume (it is not recounted
    // from the checkpoint's buffer, which holds the distilled ones too).
    assert!(ta["demo_file_transitions"].as_u64().unwrap() > 0);
    assert_eq!(ta["demo_file_transitions"], tb["demo_file_transitions"]);
    let card_b = pachs::policy::weights::ModelCard::load(&b.join("toy.json")).unwrap();
    assert_eq!(
        card.provenance["demo_file_transitions"],
        card_b.provenance["demo_file_transitions"]
    );
}

#[test]
fn the_adam_moments_matter_on_resume() {
    // The same resume with the optimiser files removed (as older checkpoints were) does not
    // reproduce the uninterrupted run: the moments are what the files restore.
    let dir = tmp("moments");
    let cfg = TrainConfig {
        distill: DistillConfig::default(),
        ..distill_cfg()
    };
    let a = dir.join("a");
    train::train(&ToyTask, &cfg, &opts(&a, false)).unwrap();
    let b = dir.join("b");
    let half = TrainConfig {
        total_steps: 600,
        ..cfg.clone()
    };
    train::train(&ToyTask, &half, &opts(&b, false)).unwrap();
    std::fs::remove_file(b.join("toy.checkpoint/param_ids.json")).unwrap();
    train::train(&ToyTask, &cfg, &opts(&b, true)).unwrap();
    assert!(
        std::fs::read(a.join("toy.safetensors")).unwrap()
            != std::fs::read(b.join("toy.safetensors")).unwrap()
    );
}

#[test]
fn warm_starts_and_demonstrations_must_match_the_task() {
    let dir = tmp("init");
    // A model to start from: no updates happen before learning_starts, so a run that ends
    // before it writes the very networks it started from.
    let base = TrainConfig {
        total_steps: 40,
        learning_starts: 10_000,
        eval_episodes: 0,
        checkpoint_every: 0,
        ..TrainConfig::for_task("toy").unwrap()
    };
    let first = dir.join("first");
    train::train(&ToyTask, &base, &opts(&first, false)).unwrap();
    let init = first.join("toy.safetensors");
    let second = dir.join("second");
    train::train(
        &ToyTask,
        &TrainConfig {
            init: Some(init.clone()),
            seed: 99,
            ..base.clone()
        },
        &opts(&second, false),
    )
    .unwrap();
    assert!(
        std::fs::read(&init).unwrap() == std::fs::read(second.join("toy.safetensors")).unwrap(),
        "a warm start begins from the init networks (a different seed would draw others)"
    );
    // Other shapes: refused, naming the init model.
    let e = train::train(
        &ToyTask,
        &TrainConfig {
            init: Some(init.clone()),
            actor_hidden: vec![32, 32],
            ..base.clone()
        },
        &opts(&dir.join("third"), false),
    )
    .unwrap_err();
    assert!(
        matches!(&e, TrainError::Config(m) if m.contains("init model")),
        "{e}"
    );
    // Demonstrations of another domain: refused, typed.
    let other = dir.join("other.demos");
    let mut d = toy_demos(2);
    d.domain = "pusht".into();
    d.save(&other).unwrap();
    let e = train::train(
        &ToyTask,
        &TrainConfig {
            demos: vec![other],
            ..base.clone()
        },
        &opts(&dir.join("fourth"), false),
    )
    .unwrap_err();
    assert!(
        matches!(e, TrainError::Demos(DemoError::Mismatch { .. })),
        "{e}"
    );
    // Bad distillation and demonstration settings are config errors.
    for cfg in [
        TrainConfig {
            demo_ratio: 1.5,
            ..base.clone()
        },
        TrainConfig {
            variant: "diagonal".into(),
            ..base.clone()
        },
        TrainConfig {
            sac: SacHyper {
                bc_weight: -1.0,
                ..SacHyper::default()
            },
            ..base.clone()
        },
        TrainConfig {
            sac: SacHyper {
                actor_sac_weight: -0.5,
                ..SacHyper::default()
            },
            ..base.clone()
        },
        // A behaviour-cloning-only actor without a BC term, without a demonstration row per
        // minibatch, without demonstrations, or with distillation rounds only after the run.
        TrainConfig {
            sac: SacHyper {
                actor_sac_weight: 0.0,
                bc_weight: 0.0,
                ..SacHyper::default()
            },
            demos: vec![dir.join("hand.demos")],
            ..base.clone()
        },
        TrainConfig {
            sac: SacHyper {
                actor_sac_weight: 0.0,
                bc_weight: 1.0,
                batch_size: 256,
                ..SacHyper::default()
            },
            demo_ratio: 0.001,
            demos: vec![dir.join("hand.demos")],
            ..base.clone()
        },
        TrainConfig {
            sac: SacHyper {
                actor_sac_weight: 0.0,
                bc_weight: 1.0,
                ..SacHyper::default()
            },
            demos: vec![],
            distill: DistillConfig::default(),
            ..base.clone()
        },
        TrainConfig {
            sac: SacHyper {
                actor_sac_weight: 0.0,
                bc_weight: 1.0,
                ..SacHyper::default()
            },
            demos: vec![],
            distill: DistillConfig {
                every: base.total_steps + 1,
                ..DistillConfig::default()
            },
            ..base.clone()
        },
        TrainConfig {
            sac: SacHyper {
                grad_clip: Some(0.0),
                ..SacHyper::default()
            },
            ..base.clone()
        },
        TrainConfig {
            distill: DistillConfig {
                every: 10,
                instances: 0,
                ..DistillConfig::default()
            },
            ..base.clone()
        },
        TrainConfig {
            distill: DistillConfig {
                every: 10,
                std_scale: f32::NAN,
                ..DistillConfig::default()
            },
            ..base.clone()
        },
    ] {
        assert!(matches!(cfg.check(), Err(TrainError::Config(_))));
    }
    // With a BC term and demonstrations, a BC-only actor is a valid setting.
    let bc_only = TrainConfig {
        sac: SacHyper {
            actor_sac_weight: 0.0,
            bc_weight: 1.0,
            ..SacHyper::default()
        },
        demos: vec![dir.join("hand.demos")],
        ..base.clone()
    };
    assert!(bc_only.check().is_ok(), "{:?}", bc_only.check());
    // So is one whose demonstrations come from a distillation round with updates after it.
    let distilled = TrainConfig {
        demos: vec![],
        learning_starts: 0,
        distill: DistillConfig {
            every: base.total_steps / 2,
            ..DistillConfig::default()
        },
        ..bc_only
    };
    assert!(distilled.check().is_ok(), "{:?}", distilled.check());
    // Not one whose first round is due at the last step, or waits for learning to start then.
    for late in [
        TrainConfig {
            distill: DistillConfig {
                every: base.total_steps,
                ..distilled.distill.clone()
            },
            ..distilled.clone()
        },
        TrainConfig {
            learning_starts: base.total_steps,
            ..distilled.clone()
        },
    ] {
        assert!(!late.distills_before_the_last_update());
        let e = late.check().unwrap_err().to_string();
        assert!(e.contains("behaviour cloning alone"), "{e}");
    }
}

#[test]
fn a_mixed_pusht_task_draws_fixed_and_random_goals() {
    use pachs::domain::pusht::{Variant, FIXED_GOAL};
    use pachs::train::tasks::PushTTask;
    let draw = |random_share: f64| {
        let task = PushTTask {
            variant: Variant::Fixed,
            near_goal: 0.0,
            random_share,
            lattice: None,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        (0..40)
            .filter(|_| task.sample(&mut rng).config().goal == FIXED_GOAL)
            .count()
    };
    assert_eq!(draw(0.0), 40);
    let fixed = draw(0.5);
    assert!(
        (8..=32).contains(&fixed),
        "{fixed} of 40 with the fixed goal"
    );
}

#[test]
fn distillation_can_search_other_instances_than_training_draws() {
    use pachs::domain::pusht::{Variant, FIXED_GOAL};
    use pachs::train::tasks::PushTTask;
    let train = PushTTask {
        variant: Variant::Fixed,
        near_goal: 1.0,
        random_share: 0.5,
        lattice: None,
    };
    // As in training unless told otherwise.
    assert!(train.distillation_task(&DistillConfig::default()).is_none());
    let d = train
        .distillation_task(&DistillConfig {
            curriculum: false,
            random_share: Some(1.0),
            ..DistillConfig::default()
        })
        .expect("a different task");
    assert_eq!((d.near_goal, d.random_share), (0.0, 1.0));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..20 {
        let dom = d.sample(&mut rng);
        assert_ne!(dom.config().goal, FIXED_GOAL, "a random goal");
    }
    // The curriculum kept: near-goal starts (within 8 cm of the goal) as in training.
    let kept = train
        .distillation_task(&DistillConfig {
            random_share: Some(0.0),
            ..DistillConfig::default()
        })
        .expect("a different task");
    assert_eq!((kept.near_goal, kept.random_share), (1.0, 0.0));
    let dom = kept.sample(&mut rng);
    let (s, g) = (dom.config().start.block, dom.config().goal);
    assert_eq!(g, FIXED_GOAL);
    assert!(((s.x - g.x).powi(2) + (s.y - g.y).powi(2)).sqrt() <= 0.08 * 2f64.sqrt() + 1e-9);
    // A share outside [0, 1] is refused.
    let cfg = TrainConfig {
        distill: DistillConfig {
            every: 10,
            random_share: Some(1.5),
            ..DistillConfig::default()
        },
        ..TrainConfig::default()
    };
    assert!(matches!(cfg.check(), Err(TrainError::Config(m)) if m.contains("random_share")));
}

/// Demonstration files larger than the demonstration ring lose their first transitions before
/// a single update: the card records how many (the run also says so on stderr).
#[test]
fn demonstrations_beyond_the_capacity_are_counted_in_the_card() {
    let dir = tmp("overflow");
    let file = dir.join("toy.demos");
    let d = toy_demos(3);
    d.save(&file).unwrap();
    let n = d.len() as u64;
    assert!(n > 5);
    let base = TrainConfig {
        total_steps: 40,
        learning_starts: 10_000,
        eval_episodes: 0,
        checkpoint_every: 0,
        demos: vec![file.clone(), file],
        ..TrainConfig::for_task("toy").unwrap()
    };
    for (capacity, loaded, lost) in [
        (2 * n as usize - 5, 2 * n, 5),
        (2 * n as usize, 2 * n, 0),
        (10_000, 2 * n, 0),
    ] {
        let out = dir.join(format!("cap{capacity}"));
        train::train(
            &ToyTask,
            &TrainConfig {
                demo_capacity: capacity,
                ..base.clone()
            },
            &opts(&out, false),
        )
        .unwrap();
        let card = pachs::policy::weights::ModelCard::load(&out.join("toy.json")).unwrap();
        assert_eq!(
            card.provenance["demo_file_transitions"], loaded,
            "{capacity}"
        );
        assert_eq!(
            card.provenance["demo_file_transitions_overwritten_at_start"], lost,
            "{capacity}"
        );
    }
}

#[test]
fn rollout_starts_are_evenly_spaced_and_end_where_the_rollout_came_closest() {
    assert_eq!(DemoStarts::indices(2, 11), vec![5, 10]);
    assert_eq!(DemoStarts::indices(1, 11), vec![10]);
    assert_eq!(
        DemoStarts::indices(3, 1),
        vec![0],
        "a prefix of the start alone"
    );
    assert_eq!(
        DemoStarts::indices(4, 3),
        vec![1, 2],
        "no repeats on a short prefix"
    );
    assert_eq!(DemoStarts::indices(3, 7), vec![2, 4, 6]);
}

/// DAgger-style collection: every demonstration starts at a state of the proposer's own failed
/// mean-action rollout (at the indices `DemoStarts::indices` names), and a rollout that reaches
/// the goal is not searched.
#[test]
fn demonstrations_from_rollouts_start_on_the_policys_own_states() {
    use pachs::domain::Domain;
    use pachs::search::rollout::{SingleRollout, SingleRolloutConfig};
    let make = |dom: &ToyDomain| {
        Ok(Box::new(Locked::new(ToyProposer::for_domain(dom))) as Box<dyn pachs::ProposerHandle>)
    };
    let (n, per, seed) = (12, 2, 11);
    // The hand proposer's mean reaches every open-field goal; a horizon at the median of its
    // rollout lengths makes about half the rollouts fail (at the horizon, short of the goal).
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut lengths: Vec<usize> = (0..n)
        .map(|_| {
            let dom = ToyTask.sample(&mut rng);
            let p = Locked::new(ToyProposer::for_domain(&dom));
            let ro = SingleRollout::new(SingleRolloutConfig { horizon: 400 })
                .unwrap()
                .plan(&dom, &p, &Budget::edges(400))
                .unwrap();
            assert!(ro.outcome.is_solved());
            ro.outcome.plan().steps()
        })
        .collect();
    lengths.sort();
    let horizon = lengths[n / 2];
    let cfg = CollectConfig {
        pachs: PachsConfig {
            threads: 1,
            ..PachsConfig::default()
        },
        budget_edges: 5_000,
        instances: n,
        seed,
        starts: DemoStarts::Rollout {
            per_instance: per,
            horizon,
        },
    };
    let mut d = Demos::new("toy", ToyTask.observation_layout(), 6, 2, "test");
    let r = train::collect_demos(
        &ToyTask,
        train::DemoProposer::PerInstance(&make),
        &cfg,
        &mut d,
        None,
    )
    .unwrap();
    // The same instances and rollouts, redone here: the observations searches may start from.
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (mut allowed, mut starts, mut failed) = (Vec::new(), Vec::new(), 0);
    for _ in 0..n {
        let dom = ToyTask.sample(&mut rng);
        let mut o = Vec::new();
        dom.observe(&dom.start(), &mut o);
        starts.push(o);
        let p = Locked::new(ToyProposer::for_domain(&dom));
        let ro = SingleRollout::new(SingleRolloutConfig { horizon })
            .unwrap()
            .plan(&dom, &p, &Budget::edges(horizon as u64))
            .unwrap();
        if ro.outcome.is_solved() {
            continue;
        }
        failed += 1;
        let states = &ro.outcome.plan().states;
        for i in DemoStarts::indices(per, states.len()) {
            let mut o = Vec::new();
            dom.observe(&states[i], &mut o);
            allowed.push(o);
        }
    }
    assert_eq!(r.rollouts_solved, n - failed);
    assert!(
        failed > 0 && r.rollouts_solved > 0,
        "a mix: {failed} failed"
    );
    assert_eq!(
        r.searches,
        allowed.len(),
        "one search per listed rollout state"
    );
    assert!(r.solved > 0 && r.solved <= r.searches);
    assert_eq!(d.episodes() as usize, r.solved);
    assert_eq!(d.len(), r.transitions);
    let mut first = Vec::new();
    let mut last_ep = u32::MAX;
    for i in 0..d.len() {
        if d.episode[i] != last_ep {
            last_ep = d.episode[i];
            first.push(d.step(i).0.to_vec());
        }
    }
    for o in &first {
        assert!(
            allowed.iter().any(|a| a == o),
            "a demonstration starts off the rollouts: {o:?}"
        );
    }
    assert!(
        first.iter().any(|o| !starts.contains(o)),
        "some demonstrations start away from the instances' starts"
    );

    // A zero count is refused before anything is searched or written.
    let before = d.len();
    let bad = CollectConfig {
        starts: DemoStarts::Rollout {
            per_instance: 0,
            horizon,
        },
        ..cfg.clone()
    };
    let e = train::collect_demos(
        &ToyTask,
        train::DemoProposer::PerInstance(&make),
        &bad,
        &mut d,
        None,
    )
    .unwrap_err();
    assert!(matches!(e, TrainError::Config(_)), "{e}");
    assert_eq!(d.len(), before);
}

/// Distillation rounds during a run can start from the actor's own failed rollouts: every round
/// logs its searches and solved rollouts, a zero count is refused at the config check, and the
/// shipped PushT stage-5 config (which uses them) parses and passes the check.
#[test]
fn distillation_rounds_can_start_from_the_actors_rollouts() {
    let out = tmp("dagger-rounds");
    let cfg = TrainConfig {
        total_steps: 900,
        checkpoint_every: 0,
        distill: DistillConfig {
            starts: DemoStarts::Rollout {
                per_instance: 2,
                horizon: 5,
            },
            curriculum: false,
            ..distill_cfg().distill
        },
        ..distill_cfg()
    };
    train::train(&ToyTask, &cfg, &opts(&out, false)).unwrap();
    let log = std::fs::read_to_string(out.join("toy_distill.jsonl")).unwrap();
    let rows: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 2, "rounds at 400 and 800 steps: {log}");
    for r in &rows {
        // A 5-step rollout reaches no toy goal from these starts: each instance gets one or
        // two searches from its rollout's states.
        let (n, s) = (
            r["instances"].as_u64().unwrap(),
            r["searches"].as_u64().unwrap(),
        );
        assert_eq!(r["rollouts_solved"], 0, "{r}");
        assert!(n <= s && s <= 2 * n, "{r}");
        assert!(r["rollout_edges_evaluated"].as_u64().unwrap() > 0, "{r}");
    }
    let bad = TrainConfig {
        distill: DistillConfig {
            starts: DemoStarts::Rollout {
                per_instance: 0,
                horizon: 5,
            },
            ..cfg.distill.clone()
        },
        ..cfg
    };
    assert!(matches!(bad.check(), Err(TrainError::Config(m)) if m.contains("distill.starts")));
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/pusht_stage5.json"),
    )
    .unwrap();
    let stage5: TrainConfig = serde_json::from_str(&text).unwrap();
    stage5.check().unwrap();
    assert_eq!(
        stage5.distill.starts,
        DemoStarts::Rollout {
            per_instance: 2,
            horizon: 200
        }
    );
}
