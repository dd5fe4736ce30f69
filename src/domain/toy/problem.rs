//! A toy problem as a request names it ([`ToyProblem`]): a configuration, by default the wall
//! with a gap.

use super::{ToyConfig, ToyDomain, ToyProposer, ToyState};
use crate::domain::spec::{HandCritic, ProblemSpec, SpecError, StateError};
use crate::domain::DomainKind;
use serde::{Deserialize, Serialize};

/// A toy problem (JSON: the fields beside `"domain": "toy"` of a request).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ToyProblem {
    /// The configuration (default: [`ToyConfig::wall_with_gap`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub toy: Option<ToyConfig>,
    /// The critic of the hand-made proposer (default: Euclidean).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hand_critic: Option<HandCritic>,
}

impl ToyProblem {
    /// The configuration `cfg`.
    pub fn config(cfg: ToyConfig) -> ToyProblem {
        ToyProblem {
            toy: Some(cfg),
            hand_critic: None,
        }
    }
}

impl ProblemSpec for ToyProblem {
    const KIND: DomainKind = DomainKind::Toy;
    const FIELDS: &'static [&'static str] = &["toy", "hand_critic"];
    /// The toy's hand-made critics are distances, not learned costs-to-go: weighted 2.
    const DEFAULT_W: f64 = 2.0;
    type Domain = ToyDomain;
    type Hand = ToyProposer;

    fn build(&self) -> Result<ToyDomain, SpecError> {
        let cfg = self.toy.clone().unwrap_or_else(ToyConfig::wall_with_gap);
        Ok(ToyDomain::new(cfg)?)
    }

    fn hand_proposer(&self, domain: &ToyDomain) -> ToyProposer {
        match self.hand_critic.unwrap_or(HandCritic::Euclidean) {
            HandCritic::Euclidean => ToyProposer::for_domain(domain),
            HandCritic::Field => ToyProposer::with_distance_field(domain, 0.1),
        }
    }

    fn parse_state(values: &[f64]) -> Result<ToyState, StateError> {
        match values {
            [x, y] => Ok(ToyState { x: *x, y: *y }),
            _ => Err(StateError::WrongLength {
                domain: Self::KIND,
                expected: 2,
                got: values.len(),
            }),
        }
    }
}
