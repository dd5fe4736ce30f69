//! Several trained models in one search: how an ensemble splits `K`, seeds its members and
//! scores, the card that lists the members, and every way such a card can be wrong.

use burn::tensor::Device;
use pachs::models::{check_model_for, ensemble_members, network_proposer};
use pachs::planner::{PlanRequest, Planner, PlannerConfig, PlannerError};
use pachs::policy::backend::BackendChoice;
use pachs::policy::ensemble::{Ensemble, EnsembleQ};
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::{SacConfig, SacModel};
use pachs::policy::weights::{self, Layout, ModelCard, QSign, SearchDefaults};
use pachs::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// A proposer whose every action value is `tag + 0.01 j` (`j`: the action's slot) and whose
/// cost-to-go of an action `a` is `10 tag + a[0]`; it records the seeds it was given.
struct Tagged {
    tag: f32,
    obs_dim: usize,
    act_dim: usize,
    seeds: Arc<Mutex<Vec<u64>>>,
    fail: bool,
    /// Answers one action fewer than asked (a broken member).
    short: bool,
}

fn tagged(tag: f32) -> Tagged {
    Tagged {
        tag,
        obs_dim: 3,
        act_dim: 2,
        seeds: Arc::default(),
        fail: false,
        short: false,
    }
}

impl Tagged {
    fn cost(&self, a: &[f32]) -> f32 {
        10.0 * self.tag + a[0]
    }
}

impl Proposer for Tagged {
    fn name(&self) -> &str {
        "tagged"
    }
    fn observation_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.act_dim
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        if self.fail {
            return Err(PolicyError::Backend("member down".into()));
        }
        self.seeds.lock().unwrap().extend_from_slice(req.seeds);
        let ad = self.act_dim;
        let mut actions = Vec::new();
        let mut q = Vec::new();
        let k = req.k - usize::from(self.short);
        for _ in 0..req.batch {
            for j in 0..k {
                let a = vec![self.tag + 0.01 * j as f32; ad];
                q.push(self.cost(&a));
                actions.extend(a);
            }
        }
        Ok(Proposals {
            batch: req.batch,
            k,
            action_dim: ad,
            actions,
            q,
        })
    }
    fn q_values(
        &mut self,
        _observations: &[f32],
        _batch: usize,
        actions: &[f32],
        _n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        Ok(actions.chunks(self.act_dim).map(|a| self.cost(a)).collect())
    }
}

fn request<'a>(obs: &'a [f32], seeds: &'a [u64], k: usize) -> ProposeRequest<'a> {
    ProposeRequest {
        observations: obs,
        batch: seeds.len(),
        k,
        include_mean: true,
        seeds,
    }
}

#[test]
fn members_propose_their_shares_in_order_and_the_critics_score_as_configured() {
    let obs = [0.0f32; 6];
    let seeds = [11u64, 12];
    for q in [EnsembleQ::Own, EnsembleQ::Mean] {
        let (a, b) = (tagged(1.0), tagged(2.0));
        let (sa, sb) = (a.seeds.clone(), b.seeds.clone());
        let mut e = Ensemble::new(vec![Box::new(a), Box::new(b)], q).unwrap();
        assert_eq!((e.len(), e.share(5, 0), e.share(5, 1)), (2, 3, 2));
        let p = e.propose(&request(&obs, &seeds, 5)).unwrap();
        p.check_shape(2, 5, 2).unwrap();
        for i in 0..2 {
            // Slots 0-2 are the first member's (its slots 0, 1, 2), 3-4 the second's (0, 1).
            let expect = [1.0, 1.01, 1.02, 2.0, 2.01];
            for (j, x) in expect.iter().enumerate() {
                assert!((p.action(i, j)[0] - x).abs() < 1e-6, "{q:?} {i} {j}");
                let own = if j < 3 { 10.0 + x } else { 20.0 + x };
                // Mean: both critics score every action, (10 + a) and (20 + a) averaged.
                let want = match q {
                    EnsembleQ::Own => own,
                    EnsembleQ::Mean => 15.0 + x,
                };
                assert!(
                    (p.q(i, j) - want).abs() < 1e-5,
                    "{q:?} {i} {j}: {}",
                    p.q(i, j)
                );
            }
        }
        // The first member keeps the request's seeds; the second draws other noise.
        assert_eq!(*sa.lock().unwrap(), vec![11, 12]);
        let sb = sb.lock().unwrap().clone();
        assert_eq!(sb.len(), 2);
        assert!(
            sb.iter().all(|s| !seeds.contains(s)) && sb[0] != sb[1],
            "{sb:?}"
        );
        // Given actions: the mean of the critics, or the first member's under `own`.
        let qv = e.q_values(&obs[..3], 1, &[0.5, 0.5], 1).unwrap();
        let want = match q {
            EnsembleQ::Own => 10.5,
            EnsembleQ::Mean => 15.5,
        };
        assert!((qv[0] - want).abs() < 1e-5, "{q:?}: {qv:?}");
    }
}

#[test]
fn a_k_below_the_member_count_leaves_the_last_members_out() {
    let (a, b, c) = (tagged(1.0), tagged(2.0), tagged(3.0));
    let sc = c.seeds.clone();
    let mut e = Ensemble::new(vec![Box::new(a), Box::new(b), Box::new(c)], EnsembleQ::Own).unwrap();
    let p = e.propose(&request(&[0.0; 3], &[5], 2)).unwrap();
    p.check_shape(1, 2, 2).unwrap();
    assert_eq!((p.action(0, 0)[0], p.action(0, 1)[0]), (1.0, 2.0));
    assert!(
        sc.lock().unwrap().is_empty(),
        "the third member was not asked"
    );
}

#[test]
fn bad_ensembles_and_failing_members_are_typed_errors() {
    assert!(matches!(
        Ensemble::new(vec![], EnsembleQ::Mean),
        Err(PolicyError::InvalidOption(_))
    ));
    let mut wide = tagged(2.0);
    wide.act_dim = 3;
    let e =
        Ensemble::new(vec![Box::new(tagged(1.0)), Box::new(wide)], EnsembleQ::Mean).unwrap_err();
    assert!(
        matches!(&e, PolicyError::Shape(m) if m.contains("member 1")),
        "{e}"
    );
    let mut down = tagged(2.0);
    down.fail = true;
    let mut e =
        Ensemble::new(vec![Box::new(tagged(1.0)), Box::new(down)], EnsembleQ::Mean).unwrap();
    assert_eq!(
        e.propose(&request(&[0.0; 3], &[1], 4)).unwrap_err(),
        PolicyError::Backend("member down".into())
    );
    // Fewer seeds than observations.
    let mut ok = Ensemble::new(
        vec![Box::new(tagged(1.0)), Box::new(tagged(2.0))],
        EnsembleQ::Own,
    )
    .unwrap();
    let unseeded = ProposeRequest {
        seeds: &[1],
        ..request(&[0.0; 6], &[1, 2], 4)
    };
    assert!(matches!(ok.propose(&unseeded), Err(PolicyError::Shape(m)) if m.contains("seeds")));
    // A member answering the wrong shape.
    let mut short = tagged(2.0);
    short.short = true;
    let mut e =
        Ensemble::new(vec![Box::new(tagged(1.0)), Box::new(short)], EnsembleQ::Own).unwrap();
    assert!(matches!(
        e.propose(&request(&[0.0; 3], &[1], 4)),
        Err(PolicyError::Shape(_))
    ));
    // Labels must match the members.
    assert!(matches!(
        Ensemble::labelled(vec![Box::new(tagged(1.0))], vec![], EnsembleQ::Own),
        Err(PolicyError::InvalidOption(_))
    ));
}

/// The toy domain's networks (6 observation values, 2 action values).
fn toy_cfg() -> SacConfig {
    SacConfig {
        obs_dim: 6,
        act_dim: 2,
        actor_hidden: vec![16, 16],
        critic_hidden: vec![16, 16],
        ..SacConfig::default()
    }
}

/// A toy model at `path` (seeded) with its card; the card's search settings list `ensemble`.
fn write_model(path: &Path, seed: u64, ensemble: &[&str], domain: &str) {
    let cfg = toy_cfg();
    let model = weights::seeded_model(&cfg, &Device::flex(), seed);
    weights::save(&model, path).unwrap();
    let card = ModelCard {
        domain: domain.into(),
        observation_layout: domain.into(),
        observation_version: 1,
        sac: cfg,
        q_sign: QSign::NegatedCost,
        q_scale: 1.0,
        obs_norm: None,
        potential: None,
        search: Some(SearchDefaults {
            std_scale: 2.0,
            ensemble: ensemble.iter().map(|s| s.to_string()).collect(),
            ..SearchDefaults::default()
        }),
        provenance: BTreeMap::new(),
    };
    card.save(&ModelCard::path_for(path)).unwrap();
}

fn scratch(name: &str) -> crate::common::Scratch {
    let d = crate::common::Scratch::new("pachs-ensemble", name);
    std::fs::create_dir_all(d.join("members")).unwrap();
    d
}

#[test]
fn a_card_listing_members_loads_them_as_one_proposer_that_plans() {
    let dir = scratch("card");
    let (a, b) = (dir.join("a.safetensors"), dir.join("members/b.safetensors"));
    write_model(&b, 2, &[], "toy");
    write_model(&a, 1, &["members/b.safetensors"], "toy");
    assert_eq!(
        ensemble_members(&a).unwrap(),
        vec![dir.join("members/b.safetensors")]
    );
    check_model_for(&a, "toy").unwrap();
    let obs: Vec<f32> = (0..12).map(|i| (i as f32 * 0.3).cos()).collect();
    let seeds = [3u64, 4];
    let mut e = network_proposer(&a, Layout::Pachs, 2.0, BackendChoice::Cpu, false).unwrap();
    assert!(
        e.name()
            .starts_with("ensemble of 2 (mean Q): a.safetensors (")
            && e.name().contains(", members/b.safetensors ("),
        "{}",
        e.name()
    );
    let p = e.propose(&request(&obs, &seeds, 6)).unwrap();
    // Against the members loaded alone: slots 0-2 are a's proposals (a's seeds), 3-5 b's,
    // and every Q is the mean of a's and b's critics.
    let load = |p: &Path| {
        NetworkProposer::load(p, Layout::Pachs, BackendChoice::Cpu)
            .unwrap()
            .with_std_scale(2.0)
            .unwrap()
    };
    let (mut ma, mut mb) = (load(&a), load(&b));
    let pa = ma.propose(&request(&obs, &seeds, 3)).unwrap();
    for i in 0..2 {
        for j in 0..3 {
            assert_eq!(p.action(i, j), pa.action(i, j));
        }
        // b's share starts with its own mean action.
        let mean_b = mb
            .propose(&request(&obs[i * 6..i * 6 + 6], &[0], 1))
            .unwrap();
        for (x, y) in p.action(i, 3).iter().zip(mean_b.action(0, 0)) {
            assert!((x - y).abs() < 1e-5);
        }
        // b's samples are drawn with remixed seeds: not what b alone draws with the request's
        // (the same batch, so rounding cannot tell them apart).
        let b_alone = mb.propose(&request(&obs, &seeds, 2)).unwrap();
        let gap = p
            .action(i, 4)
            .iter()
            .zip(b_alone.action(i, 1))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            gap > 1e-3,
            "b's sample with the request's own seed: gap {gap}"
        );
    }
    let sampled = e
        .propose(&ProposeRequest {
            include_mean: false,
            ..request(&obs, &seeds, 6)
        })
        .unwrap();
    let mean_a = ma.propose(&request(&obs, &seeds, 1)).unwrap();
    for i in 0..2 {
        assert_ne!(sampled.action(i, 0), mean_a.action(i, 0));
        assert_ne!(sampled.action(i, 3), p.action(i, 3));
    }
    let qa = ma.q_values(&obs, 2, &p.actions, 6).unwrap();
    let qb = mb.q_values(&obs, 2, &p.actions, 6).unwrap();
    for r in 0..12 {
        assert!((p.q[r] - 0.5 * (qa[r] + qb[r])).abs() < 1e-4, "{r}");
    }
    // `own`: each action keeps its proposer's Q.
    let mut card = ModelCard::load(&ModelCard::path_for(&a)).unwrap();
    card.search.as_mut().unwrap().ensemble_q = EnsembleQ::Own;
    card.save(&ModelCard::path_for(&a)).unwrap();
    let mut e = network_proposer(&a, Layout::Pachs, 2.0, BackendChoice::Cpu, false).unwrap();
    let p = e.propose(&request(&obs, &seeds, 6)).unwrap();
    for r in [0, 1, 2, 6, 7, 8] {
        assert!((p.q[r] - qa[r]).abs() < 1e-4, "{r}");
    }
    for r in [3, 4, 5, 9, 10, 11] {
        assert!((p.q[r] - qb[r]).abs() < 1e-4, "{r}");
    }
    // The planner loads the ensemble and plans with it; its report names the proposer.
    let planner = Planner::new(PlannerConfig {
        weights: [("toy".to_string(), a.clone())].into_iter().collect(),
        ..PlannerConfig::default()
    })
    .unwrap();
    let mut req = PlanRequest::for_domain(pachs::domain::DomainKind::Toy);
    req.budget.max_edges = Some(300);
    let v = planner.plan(&req, None).unwrap();
    assert!(
        v["proposer"]
            .as_str()
            .unwrap()
            .starts_with("ensemble of 2 (own Q)"),
        "{v}"
    );
    assert!(v["edges_evaluated"].as_u64().unwrap() > 0, "{v}");
}

#[test]
fn a_bad_ensemble_card_is_refused_before_anything_loads() {
    let dir = scratch("bad");
    let a = dir.join("a.safetensors");
    let refused = |what: &str| {
        let e = check_model_for(&a, "toy").unwrap_err();
        assert!(e.to_string().contains(what), "{what}: {e}");
        match Planner::new(PlannerConfig {
            weights: [("toy".to_string(), a.clone())].into_iter().collect(),
            ..PlannerConfig::default()
        }) {
            Err(PlannerError::Model(m)) => assert!(m.contains(what), "{what}: {m}"),
            other => panic!("{what}: {:?}", other.map(|_| ())),
        }
    };
    // A member that is not there.
    write_model(&a, 1, &["members/gone.safetensors"], "toy");
    refused("ensemble member `members/gone.safetensors` not found");
    assert!(network_proposer(&a, Layout::Pachs, 1.0, BackendChoice::Cpu, false).is_err());
    // A member without a card: nothing says what it was trained on.
    let bare = dir.join("members/bare.safetensors");
    weights::save(&SacModel::init(&toy_cfg(), &Device::flex()), &bare).unwrap();
    write_model(&a, 1, &["members/bare.safetensors"], "toy");
    refused("has no model card");
    // A member of another domain.
    let other = dir.join("members/panda.safetensors");
    write_model(&other, 2, &[], "panda-shelf");
    write_model(&a, 1, &["members/panda.safetensors"], "toy");
    refused("trained on `panda-shelf`");
    // A member that is an ensemble itself.
    let (b, c) = (
        dir.join("members/b.safetensors"),
        dir.join("members/c.safetensors"),
    );
    write_model(&c, 3, &[], "toy");
    write_model(&b, 2, &["c.safetensors"], "toy");
    write_model(&a, 1, &["members/b.safetensors"], "toy");
    refused("is an ensemble itself");
    assert!(network_proposer(&a, Layout::Pachs, 1.0, BackendChoice::Cpu, false).is_err());
    // The model itself, a member twice, a member trained with another step cost.
    write_model(&a, 1, &["a.safetensors"], "toy");
    refused("is the model itself");
    // Loading checks the members too, without `check_model_for` first.
    assert!(network_proposer(&a, Layout::Pachs, 1.0, BackendChoice::Cpu, false).is_err());
    write_model(
        &a,
        1,
        &["members/c.safetensors", "members/../members/c.safetensors"],
        "toy",
    );
    refused("is listed twice");
    let mut cc = ModelCard::load(&ModelCard::path_for(&c)).unwrap();
    cc.search.as_mut().unwrap().step_cost = 0.05;
    cc.save(&ModelCard::path_for(&c)).unwrap();
    write_model(&a, 1, &["members/c.safetensors"], "toy");
    refused("step cost 0.05");
    write_model(&c, 3, &[], "toy");
    check_model_for(&a, "toy").unwrap();
    // An unknown scoring rule.
    let text = std::fs::read_to_string(ModelCard::path_for(&a)).unwrap();
    let bad = text.replace("\"ensemble_q\": \"mean\"", "\"ensemble_q\": \"median\"");
    assert_ne!(bad, text);
    std::fs::write(ModelCard::path_for(&a), bad).unwrap();
    refused("median");
    // An empty entry: the card itself is malformed.
    write_model(&a, 1, &[" "], "toy");
    refused("empty path");
    // A member with other network shapes: refused when the ensemble is built.
    let wide = dir.join("members/wide.safetensors");
    let wcfg = SacConfig {
        obs_dim: 7,
        ..toy_cfg()
    };
    weights::save(&SacModel::init(&wcfg, &Device::flex()), &wide).unwrap();
    let mut card = ModelCard::load(&ModelCard::path_for(&c)).unwrap();
    card.sac = wcfg;
    card.save(&ModelCard::path_for(&wide)).unwrap();
    write_model(&a, 1, &["members/wide.safetensors"], "toy");
    let Err(e) = network_proposer(&a, Layout::Pachs, 1.0, BackendChoice::Cpu, false) else {
        panic!("a member of other shapes was accepted");
    };
    assert!(
        matches!(&e, PolicyError::Shape(m) if m.contains("member 1 (members/wide.safetensors")),
        "{e}"
    );
    // A truncated member file is reported as what it is on every backend choice. (Under
    // `auto` only a backend refusal is retried on another backend; that branch runs only when
    // the first model lands on a GPU, so a CPU-only machine does not exercise it.)
    write_model(&c, 3, &[], "toy");
    let bytes = std::fs::read(&c).unwrap();
    std::fs::write(&c, &bytes[..bytes.len() / 2]).unwrap();
    write_model(&a, 1, &["members/c.safetensors"], "toy");
    for backend in [BackendChoice::Cpu, BackendChoice::Auto] {
        let Err(e) = network_proposer(&a, Layout::Pachs, 1.0, backend, false) else {
            panic!("a truncated member was accepted on {backend:?}");
        };
        assert!(
            e.to_string().contains("malformed or truncated"),
            "{backend:?}: {e}"
        );
    }
    // A one-member card (no ensemble) loads the model alone.
    write_model(&a, 1, &[], "toy");
    let solo = network_proposer(&a, Layout::Pachs, 1.0, BackendChoice::Cpu, false).unwrap();
    assert!(!solo.name().contains("ensemble"), "{}", solo.name());
}
