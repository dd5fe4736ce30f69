//! The model card: the JSON file beside a weights file that says what the networks were
//! trained on (domain, observation layout), how their Q reads as a cost, the observation
//! normalisation and shaping potential, and the search settings that suit them.

use super::WeightsError;
use crate::policy::ensemble::EnsembleQ;
use crate::policy::sac::SacConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// How to turn the critic's output into the search's cost-to-go.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QSign {
    /// Q is a return trained on negated costs (the usual case): cost-to-go = `-Q * q_scale`.
    NegatedCost,
    /// Q already is a cost: cost-to-go = `Q * q_scale`.
    Cost,
}

/// Observation normalisation applied before the networks: `(obs - mean) / std`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation (positive).
    pub std: Vec<f32>,
}

/// One term of a shaping potential, computed from the raw (unnormalised) observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PotentialTerm {
    /// `weight * |obs[indices]|` (Euclidean norm).
    Norm {
        /// Observation indices.
        indices: Vec<usize>,
        /// Weight (cost units per unit of the norm).
        weight: f32,
    },
    /// `weight * |obs[a] - obs[b]|`.
    NormDiff {
        /// First indices.
        a: Vec<usize>,
        /// Second indices (as many as `a`).
        b: Vec<usize>,
        /// Weight.
        weight: f32,
    },
    /// `weight * |atan2(obs[sin], obs[cos])|` (an angle error given as cos and sin).
    Angle {
        /// Index of the cosine.
        cos: usize,
        /// Index of the sine.
        sin: usize,
        /// Weight.
        weight: f32,
    },
}

/// A shaping potential `Phi(obs) = -sum(terms)` (non-positive, zero at the goal): training on
/// `r + gamma * Phi(s') - Phi(s)` keeps the optimal policy (Ng et al., 1999) and shifts Q by
/// `-Phi(s)`, which the proposer adds back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Potential {
    /// The terms.
    pub terms: Vec<PotentialTerm>,
}

impl Potential {
    /// `Phi(obs)` for one raw observation.
    pub fn phi(&self, obs: &[f32]) -> f32 {
        let norm = |v: &mut dyn Iterator<Item = f32>| v.map(|x| x * x).sum::<f32>().sqrt();
        -self
            .terms
            .iter()
            .map(|t| match t {
                PotentialTerm::Norm { indices, weight } => {
                    weight * norm(&mut indices.iter().map(|i| obs[*i]))
                }
                PotentialTerm::NormDiff { a, b, weight } => {
                    weight * norm(&mut a.iter().zip(b).map(|(i, j)| obs[*i] - obs[*j]))
                }
                PotentialTerm::Angle { cos, sin, weight } => {
                    weight * obs[*sin].atan2(obs[*cos]).abs()
                }
            })
            .sum::<f32>()
    }

    /// Every index below `obs_dim`, every weight finite and non-negative.
    pub fn check(&self, obs_dim: usize) -> Result<(), CardError> {
        for t in &self.terms {
            let (idx, w): (Vec<usize>, f32) = match t {
                PotentialTerm::Norm { indices, weight } => (indices.clone(), *weight),
                PotentialTerm::NormDiff { a, b, weight } => {
                    if a.len() != b.len() {
                        return Err(CardError::NormDiffLengths {
                            a: a.len(),
                            b: b.len(),
                        });
                    }
                    (a.iter().chain(b).copied().collect(), *weight)
                }
                PotentialTerm::Angle { cos, sin, weight } => (vec![*cos, *sin], *weight),
            };
            if let Some(i) = idx.iter().find(|i| **i >= obs_dim) {
                return Err(CardError::PotentialIndex { index: *i, obs_dim });
            }
            if !(w.is_finite() && w >= 0.0) {
                return Err(CardError::PotentialWeight(w));
            }
        }
        Ok(())
    }
}

/// Why a card's potential ([`Potential::check`]) or search settings
/// ([`SearchDefaults::check`]) were refused; [`ModelCard::check`] reports it as a
/// [`WeightsError::Card`] with the same message.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CardError {
    /// A `norm_diff` term whose index lists differ in length.
    #[error("norm_diff term with {a} and {b} indices")]
    NormDiffLengths {
        /// Indices in `a`.
        a: usize,
        /// Indices in `b`.
        b: usize,
    },
    /// A potential index past the observation.
    #[error("potential index {index} is outside the observation (length {obs_dim})")]
    PotentialIndex {
        /// The index.
        index: usize,
        /// The observation's length.
        obs_dim: usize,
    },
    /// A potential weight that is negative or not finite.
    #[error("potential weight {0} must be finite and non-negative")]
    PotentialWeight(f32),
    /// A `search.std_scale` that is not finite and positive.
    #[error("search.std_scale must be finite and positive, got {0}")]
    StdScale(f32),
    /// A `search.step_cost` that is negative or not finite.
    #[error("search.step_cost must be finite and non-negative, got {0}")]
    StepCost(f64),
    /// A `search.w` that is negative or not finite.
    #[error("search.w must be finite and non-negative, got {0}")]
    W(f64),
    /// A `search.ensemble` entry that is empty.
    #[error("search.ensemble names an empty path")]
    EmptyMember,
}

/// The JSON model card that sits beside a weights file (`model.safetensors` →
/// `model.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    /// Domain name the model was trained on (`toy`, `panda-shelf`, `pusht`).
    pub domain: String,
    /// Observation layout name and version (the domain's documented contract).
    pub observation_layout: String,
    /// Observation layout version.
    pub observation_version: u32,
    /// Network shapes and constants.
    pub sac: SacConfig,
    /// Sign convention of Q.
    pub q_sign: QSign,
    /// Scale from Q units to the search's cost units.
    #[serde(default = "one")]
    pub q_scale: f32,
    /// Observation normalisation, if the trainer used one.
    #[serde(default)]
    pub obs_norm: Option<ObsNorm>,
    /// Potential-based shaping the critic was trained with, if any: the network's Q is then
    /// `Q - Phi(obs)`, and the cost-to-go is recovered as `-(Q * q_scale) - Phi(obs)`.
    #[serde(default)]
    pub potential: Option<Potential>,
    /// The search settings that suit this model (proposal spread, the critic's step cost),
    /// which `pachs plan` and `pachs bench trained` apply unless told otherwise.
    #[serde(default)]
    pub search: Option<SearchDefaults>,
    /// Where the weights come from (trainer, run, steps, machine, evaluation): free-form.
    #[serde(default)]
    pub provenance: BTreeMap<String, serde_json::Value>,
}

fn one() -> f32 {
    1.0
}

/// Search settings chosen for a model and written in its card (see [`ModelCard::search`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchDefaults {
    /// Multiplier of the actor's sampling standard deviation
    /// ([`crate::policy::network::NetworkProposer::with_std_scale`]).
    pub std_scale: f32,
    /// The per-step time cost the critic was trained with, added to every edge's cost in `g`
    /// ([`crate::search::pachs::PachsConfig::step_cost`]).
    pub step_cost: f64,
    /// Heuristic weight `w` (`None`: the command's default).
    pub w: Option<f64>,
    /// Progressive-widening rounds ([`crate::search::pachs::PachsConfig::widen`]).
    pub widen: u32,
    /// Other trained models that propose and score beside this one in every search
    /// ([`crate::policy::ensemble::Ensemble`]): weights files, relative to this card's folder
    /// unless absolute, each with its own card (same domain, observation layout and
    /// `step_cost`, no ensemble of its own), each listed once and none this model itself
    /// ([`crate::models::check_model_for`]). Empty: this model alone.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub ensemble: Vec<String>,
    /// How the ensemble's members' critics score the proposals (`mean` of all, or each
    /// proposer's `own`); ignored without `ensemble`.
    pub ensemble_q: EnsembleQ,
}

impl Default for SearchDefaults {
    fn default() -> Self {
        SearchDefaults {
            std_scale: 1.0,
            step_cost: 0.0,
            w: None,
            widen: 0,
            ensemble: Vec::new(),
            ensemble_q: EnsembleQ::default(),
        }
    }
}

/// The heuristic weight a trained model's searches use when neither its card
/// ([`SearchDefaults::w`]) nor the caller names one.
pub const MODEL_W: f64 = 5.0;

impl SearchDefaults {
    /// Rejects values the search cannot use.
    pub fn check(&self) -> Result<(), CardError> {
        if !(self.std_scale.is_finite() && self.std_scale > 0.0) {
            return Err(CardError::StdScale(self.std_scale));
        }
        if !(self.step_cost.is_finite() && self.step_cost >= 0.0) {
            return Err(CardError::StepCost(self.step_cost));
        }
        if let Some(w) = self.w {
            if !(w.is_finite() && w >= 0.0) {
                return Err(CardError::W(w));
            }
        }
        if self.ensemble.iter().any(|m| m.trim().is_empty()) {
            return Err(CardError::EmptyMember);
        }
        Ok(())
    }
}

impl ModelCard {
    /// The card path beside a weights path.
    pub fn path_for(weights: &Path) -> std::path::PathBuf {
        weights.with_extension("json")
    }

    /// Fails unless the card is of `domain` with observation layout `layout` (name, version):
    /// a model of another observation layout reads its inputs differently, so its actions and
    /// values mean nothing there.
    pub fn check_for(&self, domain: &str, layout: (&str, u32)) -> Result<(), WeightsError> {
        if self.domain != domain || self.observation_layout != layout.0 {
            return Err(WeightsError::Card(format!(
                "the model was trained on `{}` (observation layout `{}`), not `{domain}`",
                self.domain, self.observation_layout
            )));
        }
        if self.observation_version != layout.1 {
            let why = if layout.0 == "pusht" && self.observation_version == 1 {
                ": layout v1 had the T block turned by half a turn against ManiSkill's frame (v2), so its poses name other placements; retrain on v2"
            } else {
                ""
            };
            return Err(WeightsError::Card(format!(
                "the model was trained on observation layout `{}` v{}, this build's `{domain}` gives v{}{why}",
                self.observation_layout, self.observation_version, layout.1
            )));
        }
        Ok(())
    }

    /// Reads and checks a card.
    pub fn load(path: &Path) -> Result<ModelCard, WeightsError> {
        let text = std::fs::read_to_string(path).map_err(|e| WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let card: ModelCard = serde_json::from_str(&text)
            .map_err(|e| WeightsError::Card(format!("{}: {e}", path.display())))?;
        card.check()?;
        Ok(card)
    }

    /// Writes the card.
    pub fn save(&self, path: &Path) -> Result<(), WeightsError> {
        let text = serde_json::to_string_pretty(self).expect("cards serialise");
        std::fs::write(path, text).map_err(|e| WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }

    /// Internal consistency (dimensions, scales, normalisation).
    pub fn check(&self) -> Result<(), WeightsError> {
        let s = &self.sac;
        if s.obs_dim == 0 || s.act_dim == 0 {
            return Err(WeightsError::Card(format!(
                "obs_dim {} and act_dim {} must be positive",
                s.obs_dim, s.act_dim
            )));
        }
        if !(self.q_scale.is_finite() && self.q_scale > 0.0) {
            return Err(WeightsError::Card(format!(
                "q_scale must be positive and finite, got {}",
                self.q_scale
            )));
        }
        if !(s.log_std_min.is_finite()
            && s.log_std_max.is_finite()
            && s.log_std_min < s.log_std_max)
        {
            return Err(WeightsError::Card(format!(
                "log-std bounds [{}, {}] are not an interval",
                s.log_std_min, s.log_std_max
            )));
        }
        if let Some(p) = &self.potential {
            p.check(s.obs_dim)
                .map_err(|e| WeightsError::Card(e.to_string()))?;
        }
        if let Some(d) = &self.search {
            d.check().map_err(|e| WeightsError::Card(e.to_string()))?;
        }
        if let Some(n) = &self.obs_norm {
            if n.mean.len() != s.obs_dim || n.std.len() != s.obs_dim {
                return Err(WeightsError::Card(format!(
                    "obs_norm has {} means and {} stds for obs_dim {}",
                    n.mean.len(),
                    n.std.len(),
                    s.obs_dim
                )));
            }
            if !n.std.iter().all(|v| v.is_finite() && *v > 0.0)
                || !n.mean.iter().all(|v| v.is_finite())
            {
                return Err(WeightsError::Card(
                    "obs_norm values must be finite, stds positive".into(),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_search_settings_and_potentials_are_refused_with_the_value() {
        let negative = SearchDefaults {
            w: Some(-1.0),
            ..SearchDefaults::default()
        };
        assert_eq!(negative.check(), Err(CardError::W(-1.0)));
        assert_eq!(
            negative.check().unwrap_err().to_string(),
            "search.w must be finite and non-negative, got -1"
        );
        let past = Potential {
            terms: vec![PotentialTerm::Angle {
                cos: 0,
                sin: 3,
                weight: 1.0,
            }],
        };
        let e = past.check(3).unwrap_err();
        assert_eq!(
            e,
            CardError::PotentialIndex {
                index: 3,
                obs_dim: 3
            }
        );
        assert_eq!(
            e.to_string(),
            "potential index 3 is outside the observation (length 3)"
        );
    }
}
