//! Trained models for the domains: the shipped weights of each domain, their cards' search
//! settings, the check that a model fits the domain it is asked for (its observation layout),
//! and a batching dispatcher that owns the network. It stands above `policy` (the networks,
//! weights and dispatcher) and `domain` (the layouts): neither imports the other's side of it.

use crate::domain::DomainKind;
use crate::policy::backend::BackendChoice;
use crate::policy::dispatch::{Dispatcher, DispatcherConfig};
use crate::policy::ensemble::Ensemble;
use crate::policy::network::NetworkProposer;
use crate::policy::weights::{Layout, ModelCard, SearchDefaults, WeightsError};
use crate::policy::{PolicyError, Proposer};
use std::path::{Path, PathBuf};

/// Why a model was refused for a domain ([`check_model_for`], [`ensemble_members`]) or its
/// dispatcher did not start ([`network_dispatcher`]). `path` is the model asked for; `member`
/// an ensemble member its card lists, resolved against the card's folder, and `entry` that
/// member as the card writes it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A model card that cannot be read or is malformed (the model's or a member's).
    #[error(transparent)]
    Card(WeightsError),
    /// The model's card is of another domain or observation layout.
    #[error("{}: {error}", .path.display())]
    OtherDomain {
        /// The model.
        path: PathBuf,
        /// What its card says ([`ModelCard::check_for`]).
        error: WeightsError,
    },
    /// A member's card is of another domain or observation layout.
    #[error("{}: ensemble member {}: {error}", .path.display(), .member.display())]
    MemberOtherDomain {
        /// The model.
        path: PathBuf,
        /// The member.
        member: PathBuf,
        /// What its card says ([`ModelCard::check_for`]).
        error: WeightsError,
    },
    /// A member that is not there.
    #[error("{}: ensemble member `{entry}` not found ({})", .path.display(), .member.display())]
    MemberMissing {
        /// The model.
        path: PathBuf,
        /// The member as the card lists it.
        entry: String,
        /// The member.
        member: PathBuf,
    },
    /// A member that is the model itself.
    #[error("{}: ensemble member `{entry}` is the model itself", .path.display())]
    MemberIsModel {
        /// The model.
        path: PathBuf,
        /// The member as the card lists it.
        entry: String,
    },
    /// A member listed twice.
    #[error("{}: ensemble member {} is listed twice", .path.display(), .member.display())]
    MemberTwice {
        /// The model.
        path: PathBuf,
        /// The member.
        member: PathBuf,
    },
    /// A member without a card (nothing says what it was trained on).
    #[error("{}: ensemble member {} has no model card ({})", .path.display(), .member.display(), .card.display())]
    MemberWithoutCard {
        /// The model.
        path: PathBuf,
        /// The member.
        member: PathBuf,
        /// Where its card would be.
        card: PathBuf,
    },
    /// A member trained with another step cost (its costs-to-go in other units).
    #[error("{}: ensemble member {} was trained with step cost {member_step_cost}, this model with {step_cost}: their costs-to-go are not in the same units", .path.display(), .member.display())]
    MemberStepCost {
        /// The model.
        path: PathBuf,
        /// The member.
        member: PathBuf,
        /// The member's `search.step_cost`.
        member_step_cost: f64,
        /// The model's `search.step_cost`.
        step_cost: f64,
    },
    /// A member that is an ensemble itself.
    #[error("{}: ensemble member {} is an ensemble itself (its card lists members); list every model in the first card", .path.display(), .member.display())]
    MemberIsEnsemble {
        /// The model.
        path: PathBuf,
        /// The member.
        member: PathBuf,
    },
    /// The dispatcher did not start.
    #[error(transparent)]
    Dispatcher(#[from] PolicyError),
}

/// `weights/<name>.safetensors` relative to the working directory, else in the source tree.
pub fn shipped_weights(name: &str) -> Option<PathBuf> {
    let rel = Path::new("weights").join(format!("{name}.safetensors"));
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join(&rel);
    [rel, src].into_iter().find(|p| p.exists())
}

/// The shipped model of a domain (`panda-shelf` → `weights/panda_shelf.safetensors`), if the
/// domain has one and the file is there.
pub fn shipped_for(domain: &str) -> Option<PathBuf> {
    shipped_weights(domain.parse::<DomainKind>().ok()?.shipped_model()?)
}

/// The observation layout this build's `domain` gives (name, version); `None`: no such domain.
pub fn domain_layout(domain: &str) -> Option<(&'static str, u32)> {
    domain
        .parse::<DomainKind>()
        .ok()
        .map(DomainKind::observation_layout)
}

/// The search settings of the model card beside `weights`, if it has any.
pub fn card_search(weights: Option<&Path>) -> SearchDefaults {
    weights
        .map(ModelCard::path_for)
        .filter(|p| p.exists())
        .and_then(|p| ModelCard::load(&p).ok())
        .and_then(|c| c.search)
        .unwrap_or_default()
}

/// The message, for a front end that reports errors as text (the CLI's `?`).
impl From<ModelError> for String {
    fn from(e: ModelError) -> String {
        e.to_string()
    }
}

/// Refuses a model whose card (when it has one) is of another domain or observation layout,
/// and an ensemble ([`SearchDefaults::ensemble`]) with a member of another domain or layout
/// or one [`ensemble_members`] refuses.
pub fn check_model_for(path: &Path, domain: &str) -> Result<(), ModelError> {
    let card_path = ModelCard::path_for(path);
    let (Some(layout), true) = (domain_layout(domain), card_path.exists()) else {
        return Ok(());
    };
    let card = ModelCard::load(&card_path).map_err(ModelError::Card)?;
    card.check_for(domain, layout)
        .map_err(|error| ModelError::OtherDomain {
            path: path.to_path_buf(),
            error,
        })?;
    for (m, c) in members_with_cards(path)? {
        c.check_for(domain, layout)
            .map_err(|error| ModelError::MemberOtherDomain {
                path: path.to_path_buf(),
                member: m,
                error,
            })?;
    }
    Ok(())
}

/// The ensemble members the card beside `path` lists (`search.ensemble`, resolved against
/// the card's folder); empty without a card or an ensemble. Refused, naming the member: one
/// that is missing, without a card, of another `search.step_cost`, an ensemble itself, listed
/// twice, or the model itself.
pub fn ensemble_members(path: &Path) -> Result<Vec<PathBuf>, ModelError> {
    Ok(members_with_cards(path)?
        .into_iter()
        .map(|(p, _)| p)
        .collect())
}

/// [`ensemble_members`] with each member's card.
fn members_with_cards(path: &Path) -> Result<Vec<(PathBuf, ModelCard)>, ModelError> {
    let card_path = ModelCard::path_for(path);
    if !card_path.exists() {
        return Ok(Vec::new());
    }
    let card = ModelCard::load(&card_path).map_err(ModelError::Card)?;
    let own_step_cost = card.search.as_ref().map_or(0.0, |s| s.step_cost);
    let dir = card_path.parent().unwrap_or(Path::new("."));
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let mut out: Vec<(PathBuf, ModelCard)> = Vec::new();
    for entry in card.search.map(|s| s.ensemble).unwrap_or_default() {
        let m = dir.join(&entry);
        let model = path.to_path_buf();
        if !m.exists() {
            return Err(ModelError::MemberMissing {
                path: model,
                entry,
                member: m,
            });
        }
        if same(&m, path) {
            return Err(ModelError::MemberIsModel { path: model, entry });
        }
        if out.iter().any(|(o, _)| same(o, &m)) {
            return Err(ModelError::MemberTwice {
                path: model,
                member: m,
            });
        }
        let member_card = ModelCard::path_for(&m);
        if !member_card.exists() {
            return Err(ModelError::MemberWithoutCard {
                path: model,
                member: m,
                card: member_card,
            });
        }
        let c = ModelCard::load(&member_card).map_err(ModelError::Card)?;
        let step_cost = c.search.as_ref().map_or(0.0, |s| s.step_cost);
        if step_cost != own_step_cost {
            return Err(ModelError::MemberStepCost {
                path: model,
                member: m,
                member_step_cost: step_cost,
                step_cost: own_step_cost,
            });
        }
        if c.search.as_ref().is_some_and(|s| !s.ensemble.is_empty()) {
            return Err(ModelError::MemberIsEnsemble {
                path: model,
                member: m,
            });
        }
        out.push((m, c));
    }
    Ok(out)
}

/// A dispatcher thread owning the network proposer of `path` with the proposal spread
/// `std_scale`, on `backend`.
pub fn network_dispatcher(
    path: &Path,
    std_scale: f32,
    backend: BackendChoice,
    cfg: DispatcherConfig,
) -> Result<Dispatcher, ModelError> {
    network_dispatcher_layout(path, Layout::Pachs, std_scale, backend, cfg, false)
}

/// [`network_dispatcher`] for weights of any key layout (CleanRL's, ManiSkill's), optionally
/// with batch-invariant answers ([`NetworkProposer::with_batch_invariant`]).
pub fn network_dispatcher_layout(
    path: &Path,
    layout: Layout,
    std_scale: f32,
    backend: BackendChoice,
    cfg: DispatcherConfig,
    batch_invariant: bool,
) -> Result<Dispatcher, ModelError> {
    let path = path.to_path_buf();
    Ok(Dispatcher::spawn(cfg, move || {
        network_proposer(&path, layout, std_scale, backend, batch_invariant)
    })?)
}

/// The network proposer of `path` (what the dispatchers above own; built on their thread):
/// the model alone, or with the ensemble members its card lists
/// ([`crate::policy::ensemble::Ensemble`]), every member at the spread `std_scale` on
/// `backend`.
pub fn network_proposer(
    path: &Path,
    layout: Layout,
    std_scale: f32,
    backend: BackendChoice,
    batch_invariant: bool,
) -> Result<Box<dyn Proposer>, PolicyError> {
    let finish =
        |n: Result<NetworkProposer, WeightsError>| -> Result<NetworkProposer, PolicyError> {
            Ok(n.map_err(|e| PolicyError::Backend(e.to_string()))?
                .with_std_scale(std_scale)?
                .with_batch_invariant(batch_invariant))
        };
    let primary = finish(NetworkProposer::load(path, layout, backend))?;
    let members = ensemble_members(path).map_err(|e| PolicyError::InvalidOption(e.to_string()))?;
    if members.is_empty() {
        return Ok(Box::new(primary));
    }
    // The members run where the first model runs (`auto` decides, and says so, once); under
    // `auto` a member that cannot run there (a fused kernel too small for it) decides alone.
    let resolved = primary.backend();
    let dir = ModelCard::path_for(path)
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    // Labels: the first model's file name, the members' paths as the card writes them.
    let label = |p: &Path, n: &NetworkProposer, first: bool| {
        let shown = if first {
            p.file_name().map(|f| f.to_string_lossy().into_owned())
        } else {
            p.strip_prefix(&dir).ok().map(|r| r.display().to_string())
        };
        format!(
            "{} ({})",
            shown.unwrap_or_else(|| p.display().to_string()),
            n.name()
        )
    };
    let mut labels = vec![label(path, &primary, true)];
    let mut all: Vec<Box<dyn Proposer>> = vec![Box::new(primary)];
    for m in &members {
        let p = finish(match NetworkProposer::load(m, layout, resolved) {
            Err(e) if retry_member_on_auto(&e, backend, resolved) => {
                NetworkProposer::load(m, layout, BackendChoice::Auto)
            }
            other => other,
        })?;
        labels.push(label(m, &p, false));
        all.push(Box::new(p));
    }
    Ok(Box::new(Ensemble::labelled(
        all,
        labels,
        card_search(Some(path)).ensemble_q,
    )?))
}

/// Whether an ensemble member that failed to load with `err` on `resolved` (where the first
/// model runs) is tried again under `auto`: only when the user asked for `auto`, the first
/// model landed off the CPU, and the failure is a backend refusal (a fused kernel too small for
/// the member, say). A malformed member is reported as it is.
pub(crate) fn retry_member_on_auto(
    err: &WeightsError,
    asked: BackendChoice,
    resolved: BackendChoice,
) -> bool {
    matches!(err, WeightsError::Backend(_))
        && asked == BackendChoice::Auto
        && resolved != BackendChoice::Cpu
}

/// A one-line description of this machine (CPU model, cores), for result files.
pub fn machine_description() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {cores} cores")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::sac::SacConfig;
    use crate::policy::weights::QSign;

    #[test]
    fn an_ensemble_member_that_is_not_there_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("pachs-models-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.safetensors");
        let (layout, version) = domain_layout("toy").unwrap();
        ModelCard {
            domain: "toy".into(),
            observation_layout: layout.into(),
            observation_version: version,
            sac: SacConfig {
                obs_dim: 4,
                act_dim: 2,
                ..SacConfig::default()
            },
            q_sign: QSign::NegatedCost,
            q_scale: 1.0,
            obs_norm: None,
            potential: None,
            search: Some(SearchDefaults {
                ensemble: vec!["gone.safetensors".into()],
                ..SearchDefaults::default()
            }),
            provenance: Default::default(),
        }
        .save(&ModelCard::path_for(&path))
        .unwrap();
        let e = ensemble_members(&path).unwrap_err();
        assert!(
            matches!(&e, ModelError::MemberMissing { entry, .. } if entry == "gone.safetensors"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            format!(
                "{}: ensemble member `gone.safetensors` not found ({})",
                path.display(),
                dir.join("gone.safetensors").display()
            )
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_a_backend_refusal_under_auto_off_the_cpu_is_retried() {
        let backend = WeightsError::Backend("fused kernel too small".into());
        let malformed = WeightsError::Malformed("truncated".into());
        assert!(retry_member_on_auto(
            &backend,
            BackendChoice::Auto,
            BackendChoice::Fused
        ));
        assert!(retry_member_on_auto(
            &backend,
            BackendChoice::Auto,
            BackendChoice::Wgpu
        ));
        assert!(!retry_member_on_auto(
            &malformed,
            BackendChoice::Auto,
            BackendChoice::Fused
        ));
        assert!(!retry_member_on_auto(
            &backend,
            BackendChoice::Fused,
            BackendChoice::Fused
        ));
        assert!(!retry_member_on_auto(
            &backend,
            BackendChoice::Auto,
            BackendChoice::Cpu
        ));
    }
}
