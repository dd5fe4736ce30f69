//! PyTorch checkpoints read through Burn's `pytorch-reader`: CleanRL and both ManiSkill SAC
//! layouts, against outputs PyTorch computed (tests/fixtures/pt, made by
//! `scripts/make_pt_fixtures.py`, which says how), and each bad file refused by name.

use crate::common::{close, floats, pt_fixture as fixture, pt_reference as reference, rows};
use burn::tensor::Device;
use pachs::policy::backend::BackendChoice;
use pachs::policy::network::NetworkProposer;
use pachs::policy::weights::{
    self, Format, Layout, ModelCard, ObsNorm, QSign, WeightsError, CLEANRL_TUPLE_CONVERSION,
};
use pachs::policy::{ProposeRequest, Proposer};
use std::collections::BTreeMap;
use std::path::Path;

/// Loads `file` in `layout` and checks the actor's mean action and log-std and both critics
/// against PyTorch's numbers, the file's observation normalisation applied first.
fn check_against_pytorch(file: &str, layout: Layout, expect_norm: bool, expect_ln: bool) {
    let dev = Device::flex();
    let c = weights::load_checkpoint(&fixture(file), layout, None, &dev).unwrap();
    assert_eq!(c.obs_norm.is_some(), expect_norm, "{file}");
    assert_eq!(c.cfg.critic_layer_norm, expect_ln, "{file}");
    assert_eq!((c.cfg.obs_dim, c.cfg.act_dim), (5, 3));
    assert_eq!(c.cfg.actor_hidden, vec![8, 8]);
    assert_eq!(c.cfg.critic_hidden, vec![8, 8]);
    let r = reference(file);
    let (obs, act) = (rows(&r["obs"]), rows(&r["action"]));
    let (mean, log_std) = (rows(&r["mean_action"]), rows(&r["log_std"]));
    let (q1, q2) = (floats(&r["q1"]), floats(&r["q2"]));
    for i in 0..obs.len() {
        let input: Vec<f32> = match &c.obs_norm {
            None => obs[i].clone(),
            Some(n) => obs[i]
                .iter()
                .zip(n.mean.iter().zip(&n.std))
                .map(|(v, (m, s))| (v - m) / s)
                .collect(),
        };
        let ins = c.model.inspect(&c.cfg, &dev, &input, Some(&act[i]));
        for j in 0..3 {
            assert!(
                close(ins.mean_action[j], mean[i][j]),
                "{file} mean {:?} vs {:?}",
                ins.mean_action,
                mean[i]
            );
            assert!(close(ins.log_std[j], log_std[i][j]), "{file} log-std");
        }
        assert!(close(ins.q1, q1[i]), "{file} q1 {} vs {}", ins.q1, q1[i]);
        assert!(close(ins.q2, q2[i]), "{file} q2 {} vs {}", ins.q2, q2[i]);
    }
}

#[test]
fn cleanrl_pt_dict_matches_pytorch() {
    check_against_pytorch("cleanrl_dict.pt", Layout::Cleanrl, false, false);
}

#[test]
fn cleanrl_converted_safetensors_matches_pytorch() {
    // The file the module docs' two-line conversion wrote.
    check_against_pytorch(
        "cleanrl_converted.safetensors",
        Layout::Cleanrl,
        false,
        false,
    );
    let c = weights::load_checkpoint(
        &fixture("cleanrl_converted.safetensors"),
        Layout::Cleanrl,
        None,
        &Device::flex(),
    )
    .unwrap();
    assert_eq!(c.format, Format::Safetensors);
}

#[test]
fn maniskill_new_layout_with_layer_norm_and_obs_rms_matches_pytorch() {
    check_against_pytorch("maniskill_new.pt", Layout::Maniskill, true, true);
}

#[test]
fn maniskill_old_layout_matches_pytorch() {
    check_against_pytorch("maniskill_old.pt", Layout::Maniskill, false, false);
}

#[test]
fn the_proposer_normalises_with_the_checkpoints_obs_rms() {
    let mut p = NetworkProposer::load(
        &fixture("maniskill_new.pt"),
        Layout::Maniskill,
        BackendChoice::Cpu,
    )
    .unwrap();
    assert!(p.obs_norm().is_some());
    let r = reference("maniskill_new.pt");
    let (obs, mean) = (rows(&r["obs"]), rows(&r["mean_action"]));
    let flat: Vec<f32> = obs.iter().flatten().copied().collect();
    let seeds: Vec<u64> = (0..obs.len() as u64).collect();
    let out = p
        .propose(&ProposeRequest {
            observations: &flat,
            batch: obs.len(),
            k: 2,
            include_mean: true,
            seeds: &seeds,
        })
        .unwrap();
    for (i, m) in mean.iter().enumerate() {
        let first = &out.actions[i * 2 * 3..i * 2 * 3 + 3];
        for j in 0..3 {
            assert!(close(first[j], m[j]), "{first:?} vs {m:?}");
        }
    }
}

#[test]
fn plain_load_refuses_to_drop_the_checkpoints_normalisation() {
    let e = weights::load(
        &fixture("maniskill_new.pt"),
        Layout::Maniskill,
        None,
        &Device::flex(),
    )
    .unwrap_err();
    assert!(
        matches!(&e, WeightsError::Unsupported(m) if m.contains("obs_rms")),
        "{e}"
    );
}

#[test]
fn a_card_that_disagrees_with_obs_rms_is_refused() {
    let dev = Device::flex();
    let c = weights::load_checkpoint(&fixture("maniskill_new.pt"), Layout::Maniskill, None, &dev)
        .unwrap();
    let norm = c.obs_norm.clone().unwrap();
    let card = |obs_norm: ObsNorm| ModelCard {
        domain: "toy".into(),
        observation_layout: "maniskill-test".into(),
        observation_version: 1,
        sac: c.cfg.clone(),
        q_sign: QSign::NegatedCost,
        q_scale: 1.0,
        obs_norm: Some(obs_norm),
        potential: None,
        search: None,
        provenance: BTreeMap::new(),
    };
    // The same normalisation: accepted.
    assert!(weights::load_checkpoint(
        &fixture("maniskill_new.pt"),
        Layout::Maniskill,
        Some(&card(norm.clone())),
        &dev
    )
    .is_ok());
    let mut other = norm;
    other.mean[2] += 0.5;
    let e = weights::load_checkpoint(
        &fixture("maniskill_new.pt"),
        Layout::Maniskill,
        Some(&card(other)),
        &dev,
    )
    .unwrap_err();
    assert!(
        matches!(&e, WeightsError::Card(m) if m.contains("obs_rms")),
        "{e}"
    );
}

fn load_err(path: &Path, layout: Layout) -> WeightsError {
    weights::load_checkpoint(path, layout, None, &Device::flex()).unwrap_err()
}

#[test]
fn a_cleanrl_tuple_loads_directly_and_matches_pytorch() {
    // `torch.save((actor, qf1, qf2))` as CleanRL writes it: the same networks as the dict.
    check_against_pytorch("cleanrl_tuple.cleanrl_model", Layout::Cleanrl, false, false);
    let path = fixture("cleanrl_tuple.cleanrl_model");
    let before = std::fs::read(&path).unwrap();
    let c = weights::load_checkpoint(&path, Layout::Cleanrl, None, &Device::flex()).unwrap();
    assert_eq!(c.format, Format::Pytorch);
    assert_eq!(
        std::fs::read(&path).unwrap(),
        before,
        "the file is left as it was"
    );
}

#[test]
fn tuples_the_loader_cannot_map_are_refused_with_the_conversion() {
    for (file, why) in [
        ("cleanrl_tuple_legacy.cleanrl_model", "pre-1.6"),
        ("cleanrl_pair.pt", "of 2 entries"),
    ] {
        match &load_err(&fixture(file), Layout::Cleanrl) {
            WeightsError::Unsupported(m) => {
                assert!(m.contains("tuple") && m.contains(why), "{file}: {m}");
                assert!(m.contains(CLEANRL_TUPLE_CONVERSION), "{file}: {m}");
            }
            other => panic!("{file}: {other}"),
        }
    }
}

#[test]
fn three_q_networks_are_refused() {
    let e = load_err(&fixture("maniskill_num_q3.pt"), Layout::Maniskill);
    assert!(
        matches!(&e, WeightsError::Unsupported(m) if m.contains("num_q")),
        "{e}"
    );
}

#[test]
fn half_precision_is_a_dtype_error() {
    let e = load_err(&fixture("maniskill_old_f16.pt"), Layout::Maniskill);
    assert!(
        matches!(&e, WeightsError::Dtype { key, dtype } if key.starts_with("actor.") && dtype == "F16"),
        "{e}"
    );
}

#[test]
fn a_nan_weight_is_named() {
    let e = load_err(&fixture("maniskill_old_nan.pt"), Layout::Maniskill);
    assert_eq!(
        e,
        WeightsError::NonFinite {
            key: "qf2.net.2.weight".into(),
            count: 1
        }
    );
}

#[test]
fn truncated_garbage_and_wrong_layouts_are_clear_errors() {
    let dir = crate::common::Scratch::new("pachs-pt", "cut");
    let bytes = std::fs::read(fixture("maniskill_old.pt")).unwrap();
    for cut in [bytes.len() / 2, bytes.len() - 30, 600] {
        let p = dir.join(format!("cut{cut}.pt"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = load_err(&p, Layout::Maniskill);
        assert!(matches!(e, WeightsError::Malformed(_)), "cut at {cut}: {e}");
    }
    let p = dir.join("garbage.pt");
    std::fs::write(&p, b"this is not a checkpoint at all").unwrap();
    assert!(matches!(
        load_err(&p, Layout::Maniskill),
        WeightsError::Malformed(m) if m.contains("neither")
    ));
    assert!(matches!(
        load_err(&dir.join("absent.pt"), Layout::Maniskill),
        WeightsError::Io { .. }
    ));
    // A ManiSkill file read as CleanRL: its keys are not CleanRL's.
    let e = load_err(&fixture("maniskill_new.pt"), Layout::Cleanrl);
    assert!(
        matches!(&e, WeightsError::Missing(_) | WeightsError::Malformed(_)),
        "{e}"
    );
    // A CleanRL file read as ManiSkill: it has no Sequential keys to rename, and its own
    // names are ours, so it loads as it is.
    let c = weights::load_checkpoint(
        &fixture("cleanrl_dict.pt"),
        Layout::Maniskill,
        None,
        &Device::flex(),
    )
    .unwrap();
    assert_eq!(c.cfg.actor_hidden, vec![8, 8]);
}
