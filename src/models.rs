//! Trained models for the domains: the shipped weights of each domain, their cards' search
//! settings, the check that a model fits the domain it is asked for (its observation layout),
//! and a batching dispatcher that owns the network. It stands above `policy` (the networks,
//! weights and dispatcher) and `domain` (the layouts): neither imports the other's side of it.

use crate::domain::DomainKind;
use crate::policy::backend::BackendChoice;
use crate::policy::dispatch::{Dispatcher, DispatcherConfig};
use crate::policy::ensemble::Ensemble;
use crate::policy::network::NetworkProposer;
use crate::policy::weights::{Layout, ModelCard, SearchDefaults};
use crate::policy::Proposer;
use std::path::{Path, PathBuf};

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

/// Refuses a model whose card (when it has one) is of another domain or observation layout,
/// and an ensemble ([`SearchDefaults::ensemble`]) with a member of another domain or layout
/// or one [`ensemble_members`] refuses.
pub fn check_model_for(path: &Path, domain: &str) -> Result<(), String> {
    let card_path = ModelCard::path_for(path);
    let (Some(layout), true) = (domain_layout(domain), card_path.exists()) else {
        return Ok(());
    };
    let card = ModelCard::load(&card_path).map_err(|e| e.to_string())?;
    card.check_for(domain, layout)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    for (m, c) in members_with_cards(path)? {
        c.check_for(domain, layout)
            .map_err(|e| format!("{}: ensemble member {}: {e}", path.display(), m.display()))?;
    }
    Ok(())
}

/// The ensemble members the card beside `path` lists (`search.ensemble`, resolved against
/// the card's folder); empty without a card or an ensemble. Refused, naming the member: one
/// that is missing, without a card, of another `search.step_cost`, an ensemble itself, listed
/// twice, or the model itself.
pub fn ensemble_members(path: &Path) -> Result<Vec<PathBuf>, String> {
    Ok(members_with_cards(path)?
        .into_iter()
        .map(|(p, _)| p)
        .collect())
}

/// [`ensemble_members`] with each member's card.
fn members_with_cards(path: &Path) -> Result<Vec<(PathBuf, ModelCard)>, String> {
    let card_path = ModelCard::path_for(path);
    if !card_path.exists() {
        return Ok(Vec::new());
    }
    let card = ModelCard::load(&card_path).map_err(|e| e.to_string())?;
    let own_step_cost = card.search.as_ref().map_or(0.0, |s| s.step_cost);
    let dir = card_path.parent().unwrap_or(Path::new("."));
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let mut out: Vec<(PathBuf, ModelCard)> = Vec::new();
    for entry in card.search.map(|s| s.ensemble).unwrap_or_default() {
        let m = dir.join(&entry);
        let refuse = |why: String| Err(format!("{}: ensemble member {why}", path.display()));
        if !m.exists() {
            return refuse(format!("`{entry}` not found ({})", m.display()));
        }
        if same(&m, path) {
            return refuse(format!("`{entry}` is the model itself"));
        }
        if out.iter().any(|(o, _)| same(o, &m)) {
            return refuse(format!("{} is listed twice", m.display()));
        }
        let member_card = ModelCard::path_for(&m);
        if !member_card.exists() {
            return refuse(format!(
                "{} has no model card ({})",
                m.display(),
                member_card.display()
            ));
        }
        let c = ModelCard::load(&member_card).map_err(|e| e.to_string())?;
        let step_cost = c.search.as_ref().map_or(0.0, |s| s.step_cost);
        if step_cost != own_step_cost {
            return refuse(format!(
                "{} was trained with step cost {step_cost}, this model with {own_step_cost}: their costs-to-go are not in the same units",
                m.display()
            ));
        }
        if c.search.as_ref().is_some_and(|s| !s.ensemble.is_empty()) {
            return refuse(format!(
                "{} is an ensemble itself (its card lists members); list every model in the first card",
                m.display()
            ));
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
) -> Result<Dispatcher, String> {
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
) -> Result<Dispatcher, String> {
    let path = path.to_path_buf();
    Dispatcher::spawn(cfg, move || {
        network_proposer(&path, layout, std_scale, backend, batch_invariant)
    })
    .map_err(|e| e.to_string())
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
) -> Result<Box<dyn Proposer>, crate::policy::PolicyError> {
    use crate::policy::weights::WeightsError;
    let finish = |n: Result<NetworkProposer, WeightsError>| -> Result<NetworkProposer, crate::policy::PolicyError> {
        Ok(n.map_err(|e| crate::policy::PolicyError::Backend(e.to_string()))?
            .with_std_scale(std_scale)?
            .with_batch_invariant(batch_invariant))
    };
    let primary = finish(NetworkProposer::load(path, layout, backend))?;
    let members = ensemble_members(path).map_err(crate::policy::PolicyError::InvalidOption)?;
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
    err: &crate::policy::weights::WeightsError,
    asked: BackendChoice,
    resolved: BackendChoice,
) -> bool {
    matches!(err, crate::policy::weights::WeightsError::Backend(_))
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
    use crate::policy::weights::WeightsError;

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
