//! A domain's problem as a request names it: the [`ProblemSpec`] trait that each domain's
//! spec type implements in its own folder ([`super::toy::problem::ToyProblem`],
//! [`super::panda::problem::PandaProblem`], [`super::pusht::problem::PushTProblem`]), and the
//! error for a spec whose fields do not go together. The registry that holds one spec of any
//! domain is [`crate::problem::Problem`].

use super::{Domain, DomainError, DomainKind};
use crate::policy::Proposer;
use serde::de::DeserializeOwned;
use serde::Serialize;

/// One domain's problem spec: the fields a request gives (JSON, or the struct's own fields),
/// what they build, and what belongs to the domain's problems (the hand-made proposer, the
/// state layout of a request's `start`, the default weight of the critic).
pub trait ProblemSpec: Clone + Default + Serialize + DeserializeOwned + Send + Sync {
    /// The domain.
    const KIND: DomainKind;
    /// The spec's field names as JSON writes them (checked against the serde form by a test):
    /// a request's field that belongs to another domain's spec is refused by name.
    const FIELDS: &'static [&'static str];
    /// The weight `w` of the heuristic in `f = g + w h` when neither the request nor the model
    /// card sets one.
    const DEFAULT_W: f64;
    /// The domain the spec builds.
    type Domain: Domain + Clone + 'static;
    /// The domain's hand-made proposer (the planner's choice when no model is loaded).
    type Hand: Proposer + 'static;

    /// Fields that do not go together (found without building anything).
    fn check(&self) -> Result<(), FieldError> {
        Ok(())
    }

    /// Builds the problem.
    fn build(&self) -> Result<Self::Domain, SpecError>;

    /// The hand-made proposer for `domain` (built from this spec).
    fn hand_proposer(&self, domain: &Self::Domain) -> Self::Hand;

    /// Reads a state from its [`super::Domain::state_to_vec`] layout (a request's `start`).
    fn parse_state(values: &[f64]) -> Result<<Self::Domain as super::Domain>::State, StateError>;
}

/// Why a request's `start` is not a state of the domain ([`ProblemSpec::parse_state`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StateError {
    /// Not as many values as the domain's state layout has.
    #[error("a {domain} state takes {expected} {}", state_values(*.domain))]
    WrongLength {
        /// The domain.
        domain: DomainKind,
        /// The values its state layout has.
        expected: usize,
        /// The values given.
        got: usize,
    },
}

/// What a state's values are, as [`StateError::WrongLength`] names them after their count.
fn state_values(domain: DomainKind) -> &'static str {
    match domain {
        DomainKind::Toy => "values",
        DomainKind::PandaShelf => "joint values",
        DomainKind::Pusht => "values (pusher x, y, block x, y, yaw)",
    }
}

/// Why a spec did not build.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpecError {
    /// A field's value is out of range or malformed.
    #[error("{0}")]
    Invalid(String),
    /// Fields that do not go together.
    #[error(transparent)]
    Field(#[from] FieldError),
    /// The domain refused the problem (a start in collision, a goal outside the limits).
    #[error(transparent)]
    Domain(#[from] DomainError),
}

/// A request's fields that do not go together, by the fields' names (a front end names them
/// in its own words: `pachs plan` says `--instance-seed` for `instance_seed`, see
/// [`FieldError::describe`]). Found without a model or a domain.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FieldError {
    /// `field` belongs to requests of `domains`, not to this request's `domain`.
    OtherDomain {
        /// The field given.
        field: &'static str,
        /// The domains it applies to.
        domains: Vec<DomainKind>,
        /// The request's domain.
        domain: DomainKind,
    },
    /// `config` is the whole problem, and `beside` (fields that would pick another) were given
    /// with it: they are refused rather than silently ignored.
    ProblemGiven {
        /// The field that holds the problem (`pusht`).
        config: &'static str,
        /// The fields that may not be given beside it.
        beside: &'static [&'static str],
    },
    /// Two fields that each pick the problem.
    Exclusive(&'static str, &'static str),
}

impl FieldError {
    /// The fields the error is about.
    pub fn fields(&self) -> Vec<&'static str> {
        match self {
            FieldError::OtherDomain { field, .. } => vec![*field],
            FieldError::ProblemGiven { config, beside } => std::iter::once(*config)
                .chain(beside.iter().copied())
                .collect(),
            FieldError::Exclusive(a, b) => vec![*a, *b],
        }
    }

    /// The error in words, each field as `name` writes it (the [`Display`](std::fmt::Display)
    /// form uses the JSON field names in backticks).
    pub fn describe(&self, name: impl Fn(&str) -> String) -> String {
        match self {
            FieldError::OtherDomain {
                field,
                domains,
                domain,
            } => {
                let names: Vec<&str> = domains.iter().map(|d| d.name()).collect();
                format!(
                    "{} applies to {} requests, not {domain}",
                    name(field),
                    names.join(" and ")
                )
            }
            FieldError::ProblemGiven { config, beside } => {
                let list: Vec<String> = beside.iter().map(|f| name(f)).collect();
                let list = match list.split_last() {
                    Some((last, [])) => last.clone(),
                    Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
                    None => String::new(),
                };
                format!(
                    "{} names the whole problem: give it without {list}",
                    name(config)
                )
            }
            FieldError::Exclusive(a, b) => {
                format!("give either {} or {}, not both", name(a), name(b))
            }
        }
    }
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe(|field| format!("`{field}`")))
    }
}

impl std::error::Error for FieldError {}

/// The critic of a hand-made proposer (toy and Panda-Shelf specs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HandCritic {
    /// Straight-line distance to the goal (obstacle-blind).
    Euclidean,
    /// An obstacle-aware distance field (a stand-in for a trained critic).
    Field,
}

impl std::str::FromStr for HandCritic {
    type Err = crate::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "euclidean" => Ok(HandCritic::Euclidean),
            "field" => Ok(HandCritic::Field),
            other => Err(crate::util::UnknownName::new(
                "critic",
                other,
                "euclidean, field",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::panda::problem::PandaProblem;
    use crate::domain::pusht::problem::PushTProblem;
    use crate::domain::toy::problem::ToyProblem;

    #[test]
    fn a_start_of_the_wrong_length_is_refused_with_the_layout() {
        let e = ToyProblem::parse_state(&[0.0; 3]).unwrap_err();
        assert_eq!(
            e,
            StateError::WrongLength {
                domain: DomainKind::Toy,
                expected: 2,
                got: 3
            }
        );
        assert_eq!(e.to_string(), "a toy state takes 2 values");
        let e = PushTProblem::parse_state(&[0.0; 2]).unwrap_err();
        assert!(matches!(
            e,
            StateError::WrongLength {
                expected: 5,
                got: 2,
                ..
            }
        ));
        assert_eq!(
            e.to_string(),
            "a pusht state takes 5 values (pusher x, y, block x, y, yaw)"
        );
        let e = PandaProblem::parse_state(&[]).unwrap_err();
        assert!(matches!(
            e,
            StateError::WrongLength {
                expected: 7,
                got: 0,
                ..
            }
        ));
        assert_eq!(e.to_string(), "a panda-shelf state takes 7 joint values");
    }

    #[test]
    fn an_unknown_critic_is_refused_by_name() {
        let e = "learned".parse::<HandCritic>().unwrap_err();
        assert_eq!(e.name, "learned");
        assert_eq!(e.to_string(), "unknown critic `learned` (euclidean, field)");
    }
}
