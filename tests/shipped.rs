//! The models shipped in `weights/`: their cards agree with the domains and with what the
//! weights do (the card's evaluation is recomputed), and PACHS plans with them.

use pachs::domain::Domain;
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::network::NetworkProposer;
use pachs::policy::weights::{Layout, ModelCard};
use pachs::search::pachs::{Pachs, PachsConfig};
use pachs::search::rollout::{SingleRollout, SingleRolloutConfig};
use pachs::search::{verify_plan, Budget};
use pachs::train::eval;
use pachs::train::tasks::{PandaShelfTask, PushTTask, Task};
use std::path::PathBuf;

fn weights(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("weights")
        .join(format!("{name}.safetensors"))
}

fn load(name: &str) -> (NetworkProposer, ModelCard) {
    let path = weights(name);
    let card = ModelCard::load(&ModelCard::path_for(&path)).expect("card");
    let p = NetworkProposer::load(&path, Layout::Pachs, BackendChoice::Cpu).expect("weights");
    (p, card)
}

/// The card's single-rollout evaluation, recomputed on the same test instances. Bit-identical on
/// the machine that trained the model; another CPU's float rounding may flip a rollout or two.
fn recompute<T: Task>(name: &str, task: &T) {
    let (p, card) = load(name);
    let e = &card.provenance["evaluation"];
    let episodes = e["episodes"].as_u64().unwrap() as usize;
    let horizon = e["horizon"].as_u64().unwrap() as usize;
    assert_eq!(episodes, 100, "the card reports the 100 test instances");
    let again = eval::evaluate(&task.test_set(episodes), p, horizon);
    let card_successes = e["successes"].as_u64().unwrap() as i64;
    assert!(
        (again.successes as i64 - card_successes).abs() <= 2,
        "{name}: card says {card_successes} successes, the weights give {}",
        again.successes
    );
}

#[test]
fn shipped_cards_describe_their_domains() {
    let panda = PandaShelfTask::default();
    let d = &panda.test_set(1)[0];
    let (p, card) = load("panda_shelf");
    assert_eq!(card.domain, "panda-shelf");
    assert_eq!(card.sac.obs_dim, d.observation_dim());
    assert_eq!(card.sac.act_dim, d.action_dim());
    assert_eq!(
        card.observation_version,
        pachs::domain::panda::OBSERVATION_VERSION
    );
    assert!(card.potential.is_some());
    drop(p);
    let pusht = PushTTask::new(pachs::domain::pusht::Variant::Fixed);
    let d = &pusht.test_set(1)[0];
    let (_, card) = load("pusht");
    assert_eq!(card.domain, "pusht");
    assert_eq!(card.sac.obs_dim, d.observation_dim());
    assert_eq!(card.sac.act_dim, d.action_dim());
    assert_eq!(
        card.observation_version,
        pachs::domain::pusht::OBSERVATION_VERSION
    );
    for c in [load("panda_shelf").1, card] {
        for key in [
            "config",
            "steps",
            "updates",
            "wall_s",
            "machine",
            "command",
            "evaluation",
        ] {
            assert!(
                c.provenance.contains_key(key),
                "{}: provenance lacks {key}",
                c.domain
            );
        }
    }
}

#[test]
fn the_panda_card_evaluation_is_what_the_weights_do() {
    recompute("panda_shelf", &PandaShelfTask::default());
}

#[test]
fn the_pusht_card_evaluation_is_what_the_weights_do() {
    recompute(
        "pusht",
        &PushTTask::new(pachs::domain::pusht::Variant::Fixed),
    );
}

#[test]
fn the_pusht_ensemble_members_card_evaluation_is_what_its_weights_do() {
    recompute(
        "pusht_stage7",
        &PushTTask::new(pachs::domain::pusht::Variant::Fixed),
    );
    // Stage 9 was trained, and its card evaluated, on random goals.
    recompute(
        "pusht_stage9",
        &PushTTask::new(pachs::domain::pusht::Variant::Random),
    );
}

#[test]
fn pachs_with_the_shipped_panda_model_solves_what_its_rollout_solves_and_more() {
    let task = PandaShelfTask::default();
    let domains = task.test_set(6);
    let path = weights("panda_shelf");
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || {
        NetworkProposer::load(&path, Layout::Pachs, BackendChoice::Cpu)
            .map_err(|e| pachs::policy::PolicyError::Backend(e.to_string()))
    })
    .unwrap();
    let rollout = SingleRollout::new(SingleRolloutConfig { horizon: 100 }).unwrap();
    let planner = Pachs::new(PachsConfig {
        threads: 2,
        k: 8,
        w: 5.0,
        ..PachsConfig::default()
    })
    .unwrap();
    let (mut by_rollout, mut by_pachs) = (0, 0);
    for dom in &domains {
        let r = rollout.plan(dom, &d, &Budget::unlimited()).unwrap();
        let p = planner.plan(dom, &d, &Budget::edges(20_000)).unwrap();
        if p.outcome.is_solved() {
            verify_plan(dom, p.outcome.plan()).unwrap();
            by_pachs += 1;
        }
        if r.outcome.is_solved() {
            by_rollout += 1;
        }
        assert!(p.stats.batching.as_ref().unwrap().requests > 0);
    }
    eprintln!("first 6 test instances: single rollout {by_rollout}, PACHS {by_pachs}");
    assert!(by_pachs >= by_rollout);
    assert!(
        by_pachs >= 3,
        "PACHS with the trained model solved {by_pachs} of 6"
    );
}

#[test]
fn the_shipped_pusht_ensemble_loads_as_its_card_says_and_plans() {
    use pachs::models::{check_model_for, ensemble_members, network_proposer};
    let path = weights("pusht");
    let card = ModelCard::load(&ModelCard::path_for(&path)).unwrap();
    let search = card
        .search
        .clone()
        .expect("the PushT card has search settings");
    let members = ensemble_members(&path).unwrap();
    assert_eq!(members.len(), search.ensemble.len());
    assert!(
        !members.is_empty(),
        "the shipped PushT model is an ensemble"
    );
    check_model_for(&path, "pusht").unwrap();
    for m in &members {
        let c = ModelCard::load(&ModelCard::path_for(m)).unwrap();
        assert_eq!(
            (c.sac.obs_dim, c.sac.act_dim),
            (card.sac.obs_dim, card.sac.act_dim)
        );
        assert!(c.provenance.contains_key("command"), "{}", m.display());
    }
    let want = format!(
        "ensemble of {} ({} Q)",
        members.len() + 1,
        match search.ensemble_q {
            pachs::policy::ensemble::EnsembleQ::Mean => "mean",
            pachs::policy::ensemble::EnsembleQ::Own => "own",
        }
    );
    let std_scale = search.std_scale;
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || {
        network_proposer(&path, Layout::Pachs, std_scale, BackendChoice::Cpu, false)
    })
    .unwrap();
    let name = pachs::policy::ProposerHandle::name(&d);
    assert!(name.starts_with(&want), "{name}");
    let task = PushTTask::new(pachs::domain::pusht::Variant::Fixed);
    let dom = &task.test_set(1)[0];
    let planner = Pachs::new(PachsConfig {
        threads: 2,
        k: 8,
        w: search.w.unwrap_or(5.0),
        ..PachsConfig::default()
    })
    .unwrap();
    let r = planner.plan(dom, &d, &Budget::edges(100_000)).unwrap();
    assert!(r.outcome.is_solved(), "fixed-goal test instance 0 unsolved");
    verify_plan(dom, r.outcome.plan()).unwrap();
}
