//! The models shipped in `weights/`: their cards agree with the domains and with what the
//! weights do (the card's evaluation is recomputed), and PACHS plans with them.

use crate::common::{json_ok, pachs as pachs_cli};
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
fn the_cards_search_settings_are_the_defaults_of_bench_and_plan() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "trained",
            "--domain",
            "panda-shelf",
            "--instances",
            "2",
            "--budget",
            "2000",
            "--json",
        ];
        if !extra.contains(&"--algos") {
            args.extend_from_slice(&["--algos", "single-rollout,pachs"]);
        }
        args.extend_from_slice(extra);
        json_ok(&pachs_cli(&args))
    };
    let (_, card) = load("panda_shelf");
    let search = card
        .search
        .expect("the shipped Panda card has search settings");
    let v = run(&[]);
    assert_eq!(v["std_scale"].as_f64().unwrap(), search.std_scale as f64);
    assert_eq!(v["w"].as_f64().unwrap(), search.w.unwrap());
    let algos: Vec<&str> = v["algorithms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["algorithm"].as_str().unwrap())
        .collect();
    assert_eq!(algos, ["single-rollout", "pachs"]);
    // PACHS's row scores its solutions with the values it ranked by, one per solution state;
    // the rollout has none to give.
    let (single, pachs_row) = (&v["algorithms"][0], &v["algorithms"][1]);
    assert!(pachs_row["solved"].as_u64().unwrap() > 0, "{pachs_row}");
    assert_eq!(
        pachs_row["ranked_spearman_states"],
        pachs_row["critic_spearman_states"]
    );
    assert!(pachs_row["ranked_spearman_states"].as_u64().unwrap() > 0);
    assert_eq!(single["ranked_spearman_states"], 0, "{single}");
    assert_eq!(
        v["k"].as_u64().unwrap() as usize,
        pachs::search::pachs::PachsConfig::default().k
    );
    // A flag wins over the card.
    let v = run(&["--std-scale", "2", "--w", "1.5", "--k", "2"]);
    assert_eq!(v["std_scale"].as_f64().unwrap(), 2.0);
    assert_eq!(v["w"].as_f64().unwrap(), 1.5);
    assert_eq!(v["k"].as_u64().unwrap(), 2);
    // `--k` reaches the searches: with the critic off PACHS evaluates every proposed edge and
    // beam search every sample (about 8 per expansion at the default K), so at most K = 2.
    let v = run(&["--k", "2", "--algos", "pachs-critic-off,beam"]);
    for a in v["algorithms"].as_array().unwrap() {
        let epe = a["edges_per_expansion"].as_f64().unwrap();
        assert!(
            epe > 0.0 && epe <= 2.0,
            "{}: edges per expansion {epe} with K = 2",
            a["algorithm"]
        );
    }
    // Epsilon-greedy OPEN: off by default (no random picks), and at epsilon 1 with the critic
    // off (every proposed edge evaluated, so OPEN holds several) the rows count the random picks.
    let picks = |v: &serde_json::Value| -> u64 {
        v["algorithms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["random_picks"].as_u64().expect("random_picks"))
            .sum()
    };
    let v = run(&["--algos", "pachs-critic-off"]);
    // At w = 0 the critic's values ordered nothing: no ranked Spearman.
    assert!(v["algorithms"][0]["ranked_spearman"].is_null(), "{v}");
    assert_eq!(v["algorithms"][0]["ranked_spearman_states"], 0);
    assert_eq!(v["epsilon"].as_f64().unwrap(), 0.0);
    assert_eq!(picks(&v), 0);
    let v = run(&["--algos", "pachs-critic-off", "--epsilon", "1"]);
    assert_eq!(v["epsilon"].as_f64().unwrap(), 1.0);
    assert!(picks(&v) > 0, "{v}");
    // K = 0 is refused.
    let out = pachs_cli(&["bench", "trained", "--domain", "panda-shelf", "--k", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--k and --threads must be positive"));
    // An unknown algorithm name is refused.
    let out = pachs_cli(&[
        "bench",
        "trained",
        "--domain",
        "panda-shelf",
        "--algos",
        "dijkstra",
    ]);
    assert_eq!(out.status.code(), Some(2));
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

#[test]
fn bench_trained_plans_pusht_on_another_lattice_when_asked() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "trained",
            "--domain",
            "pusht",
            "--variant",
            "random",
            "--instances",
            "1",
            "--budget",
            "200",
            "--algos",
            "pachs",
            "--json",
        ];
        args.extend_from_slice(extra);
        pachs_cli(&args)
    };
    let json = |out: std::process::Output| json_ok(&out);
    let default = pachs::domain::pusht::PushTConfig::default();
    let v = json(run(&[]));
    assert_eq!(
        v["key_resolution"].as_f64().unwrap(),
        default.key_resolution
    );
    assert_eq!(
        v["yaw_resolution"].as_f64().unwrap(),
        default.yaw_resolution
    );
    // The instances' domains carry the cell asked for (the other one stays the domain's).
    assert_ne!(default.key_resolution, 0.02);
    let v = json(run(&["--key-resolution", "0.02"]));
    assert_eq!(v["key_resolution"].as_f64().unwrap(), 0.02);
    assert_eq!(
        v["yaw_resolution"].as_f64().unwrap(),
        default.yaw_resolution
    );
    assert!(v["algorithms"][0]["mean_edges_evaluated"].as_f64().unwrap() > 0.0);
    let v = json(run(&["--yaw-resolution", "0.2"]));
    assert_eq!(
        v["key_resolution"].as_f64().unwrap(),
        default.key_resolution
    );
    assert_eq!(v["yaw_resolution"].as_f64().unwrap(), 0.2);
    // A cell that is not positive is the domain's refusal; off PushT the flags are refused.
    let out = run(&["--yaw-resolution", "0"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("yaw_resolution"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = pachs_cli(&[
        "bench",
        "trained",
        "--domain",
        "panda-shelf",
        "--key-resolution",
        "0.01",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("apply to pusht only"));
}
