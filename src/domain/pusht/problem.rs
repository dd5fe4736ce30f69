//! A PushT problem as a request names it ([`PushTProblem`]): a test-set instance of a variant,
//! a fresh instance drawn with a seed, or a whole configuration.

use super::proposer::PushTHandProposer;
use super::{geometry::Pose2, PushTConfig, PushTDomain, PushTState, SuccessRule, Variant};
use crate::domain::spec::{FieldError, ProblemSpec, SpecError, StateError};
use crate::domain::DomainKind;
use serde::{Deserialize, Serialize};

/// PushT instances drawn by `instance_seed` are instance `FRESH_PUSHT + seed` of the variant's
/// generator: far above every test id.
pub const FRESH_PUSHT: u64 = 1 << 40;

/// A PushT problem (JSON: the fields beside `"domain": "pusht"` of a request).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushTProblem {
    /// Test-set index of `variant` (default 0) when no configuration or seed is given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<u64>,
    /// The variant of `instance` or `instance_seed` (default `fixed`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    /// A fresh instance of `variant` drawn with this seed (never a test-set instance) instead
    /// of the test-set `instance`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance_seed: Option<u64>,
    /// A whole configuration (a spec that also names `instance`, `instance_seed` or `variant`
    /// is refused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pusht: Option<PushTConfig>,
    /// The goal test's rule (`exact`, `maniskill`) over the instance's or the configuration's
    /// own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub success: Option<SuccessRule>,
}

impl PushTProblem {
    /// Test-set instance `id` of `variant`.
    pub fn test(variant: Variant, id: u64) -> PushTProblem {
        PushTProblem {
            instance: Some(id),
            variant: Some(variant),
            ..PushTProblem::default()
        }
    }

    /// A fresh instance of `variant` drawn with `seed`.
    pub fn fresh(variant: Variant, seed: u64) -> PushTProblem {
        PushTProblem {
            instance_seed: Some(seed),
            variant: Some(variant),
            ..PushTProblem::default()
        }
    }

    /// The whole configuration `cfg`.
    pub fn config(cfg: PushTConfig) -> PushTProblem {
        PushTProblem {
            pusht: Some(cfg),
            ..PushTProblem::default()
        }
    }

    /// The configuration this spec names (checked first: see [`ProblemSpec::check`]).
    pub fn configuration(&self) -> Result<PushTConfig, SpecError> {
        self.check()?;
        let v = self.variant.unwrap_or(Variant::Fixed);
        let mut cfg = match (&self.pusht, self.instance_seed) {
            (Some(c), _) => c.clone(),
            // Fresh instances live far above the test ids (as in `pachs plan`).
            (None, Some(seed)) => super::instance(
                v,
                FRESH_PUSHT.checked_add(seed).ok_or_else(|| {
                    SpecError::Invalid(format!(
                        "instance_seed must be below 2^64 - 2^40, got {seed}"
                    ))
                })?,
            ),
            (None, None) => super::instance(v, self.instance.unwrap_or(0)),
        };
        if let Some(rule) = self.success {
            cfg.success = rule;
        }
        Ok(cfg)
    }
}

impl ProblemSpec for PushTProblem {
    const KIND: DomainKind = DomainKind::Pusht;
    const FIELDS: &'static [&'static str] =
        &["instance", "variant", "instance_seed", "pusht", "success"];
    const DEFAULT_W: f64 = crate::policy::weights::MODEL_W;
    type Domain = PushTDomain;
    type Hand = PushTHandProposer;

    fn check(&self) -> Result<(), FieldError> {
        if self.pusht.is_some()
            && (self.instance.is_some() || self.instance_seed.is_some() || self.variant.is_some())
        {
            return Err(FieldError::ProblemGiven {
                config: "pusht",
                beside: &["instance", "instance_seed", "variant"],
            });
        }
        if self.instance.is_some() && self.instance_seed.is_some() {
            return Err(FieldError::Exclusive("instance", "instance_seed"));
        }
        Ok(())
    }

    fn build(&self) -> Result<PushTDomain, SpecError> {
        Ok(PushTDomain::new(self.configuration()?)?)
    }

    fn hand_proposer(&self, domain: &PushTDomain) -> PushTHandProposer {
        PushTHandProposer::new(domain.config())
    }

    fn parse_state(values: &[f64]) -> Result<PushTState, StateError> {
        match values {
            [px, py, bx, by, yaw] => Ok(PushTState {
                pusher: [*px, *py],
                block: Pose2::new(*bx, *by, *yaw),
            }),
            _ => Err(StateError::WrongLength {
                domain: Self::KIND,
                expected: 5,
                got: values.len(),
            }),
        }
    }
}
