//! The problem registry: [`Problem`] holds one problem spec of any domain (JSON: an object
//! tagged by `"domain"`, the spec's fields beside the tag), and [`Problem::visit`] is the one
//! place that turns a spec into its domain, typed: the planner (and through it `pachs plan`,
//! `pachs serve` and the closed-loop client) hands it a [`ProblemVisitor`], which receives the
//! built domain, its hand-made proposer and the spec's type (start layout, default weight).
//!
//! Adding a domain is a folder under `src/domain/` with a spec type implementing
//! [`ProblemSpec`], plus one variant here and one arm in each match on it below (the compiler
//! names them; `docs/architecture.md` walks through it).

pub use crate::domain::panda::problem::PandaProblem;
use crate::domain::panda::problem::TestSet;
pub use crate::domain::pusht::problem::PushTProblem;
pub use crate::domain::spec::{FieldError, HandCritic, ProblemSpec, SpecError, StateError};
pub use crate::domain::toy::problem::ToyProblem;
use crate::domain::DomainKind;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// One problem of any domain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "domain", rename_all = "kebab-case")]
pub enum Problem {
    /// A toy problem.
    Toy(ToyProblem),
    /// A Panda-Shelf problem.
    PandaShelf(PandaProblem),
    /// A PushT problem.
    Pusht(PushTProblem),
}

/// What is done with a built problem: [`Problem::visit`] calls [`ProblemVisitor::visit`] with
/// the spec (its type gives the start layout, [`ProblemSpec::parse_state`], and the default
/// weight) and the domain.
pub trait ProblemVisitor {
    /// The visit's result.
    type Out;
    /// Visits one built problem (the visitor asks the spec for its hand-made proposer,
    /// [`ProblemSpec::hand_proposer`], only when it plans with it).
    fn visit<S: ProblemSpec>(self, spec: &S, domain: &S::Domain) -> Self::Out;
}

/// Problems that are built once and kept across requests (the Panda-Shelf test set), shared by
/// every [`Problem::visit`] given the same cache.
#[derive(Default)]
pub struct ProblemCache {
    panda: TestSet,
}

impl ProblemCache {
    /// Builds `kind`'s kept problems now (the Panda-Shelf test set, on every core) rather than
    /// on first use; returns how many this call built (0 for the domains that keep none).
    pub fn prepare(&self, kind: DomainKind) -> usize {
        match kind {
            DomainKind::PandaShelf => self.panda.build_all(),
            DomainKind::Toy | DomainKind::Pusht => 0,
        }
    }
}

impl Problem {
    /// The default problem of `kind` (every field of its spec at its default).
    pub fn default_for(kind: DomainKind) -> Problem {
        match kind {
            DomainKind::Toy => Problem::Toy(ToyProblem::default()),
            DomainKind::PandaShelf => Problem::PandaShelf(PandaProblem::default()),
            DomainKind::Pusht => Problem::Pusht(PushTProblem::default()),
        }
    }

    /// The problem's domain.
    pub fn kind(&self) -> DomainKind {
        match self {
            Problem::Toy(_) => DomainKind::Toy,
            Problem::PandaShelf(_) => DomainKind::PandaShelf,
            Problem::Pusht(_) => DomainKind::Pusht,
        }
    }

    /// Fields that do not go together ([`ProblemSpec::check`]).
    pub fn check(&self) -> Result<(), FieldError> {
        match self {
            Problem::Toy(s) => s.check(),
            Problem::PandaShelf(s) => s.check(),
            Problem::Pusht(s) => s.check(),
        }
    }

    /// Builds the problem and hands it to `visitor` (the spec checked first). `cache` keeps the
    /// problems that are built once ([`ProblemCache`]).
    pub fn visit<V: ProblemVisitor>(
        &self,
        cache: &ProblemCache,
        visitor: V,
    ) -> Result<V::Out, SpecError> {
        self.check()?;
        // The Panda-Shelf test set is built once per cache; every other problem per call.
        if let Problem::PandaShelf(s) = self {
            if let Some(id) = s.test_index() {
                if let Some(d) = cache.panda.get(id) {
                    return Ok(visitor.visit(s, d));
                }
            }
        }
        match self {
            Problem::Toy(s) => Ok(visitor.visit(s, &s.build()?)),
            Problem::PandaShelf(s) => Ok(visitor.visit(s, &s.build()?)),
            Problem::Pusht(s) => Ok(visitor.visit(s, &s.build()?)),
        }
    }

    /// The problem of a JSON object (`"domain"` and the spec's fields). A field of another
    /// domain's spec is a [`FieldError::OtherDomain`]; any other fault is
    /// [`SpecError::Invalid`] with serde's message.
    pub fn from_json(mut object: Map<String, Value>) -> Result<Problem, SpecError> {
        // A null field is a field not given (clients that write every optional field, and the
        // flat request form of earlier versions, send `"instance": null` on the toy).
        object.retain(|k, v| k == "domain" || !v.is_null());
        let kind: DomainKind = match object.get("domain") {
            None => return Err(SpecError::Invalid("missing field `domain`".into())),
            Some(Value::String(s)) => s
                .parse()
                .map_err(|e: crate::util::UnknownName| SpecError::Invalid(e.to_string()))?,
            Some(other) => {
                return Err(SpecError::Invalid(format!(
                    "`domain` must be a string, got {other}"
                )))
            }
        };
        for key in object.keys().filter(|k| *k != "domain") {
            check_owner(kind, key)?;
            if !DomainKind::ALL
                .iter()
                .any(|k| fields(*k).contains(&key.as_str()))
            {
                return Err(SpecError::Invalid(format!(
                    "unknown field `{key}` (a request takes `start`, `algorithm`, `params`, \
                     `budget`, `proposer` and its problem's fields; a {kind} problem's: {})",
                    fields(kind)
                        .iter()
                        .map(|f| format!("`{f}`"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
        }
        serde_json::from_value(Value::Object(object)).map_err(|e| SpecError::Invalid(e.to_string()))
    }
}

/// The field names of `kind`'s spec ([`ProblemSpec::FIELDS`]).
pub fn fields(kind: DomainKind) -> &'static [&'static str] {
    match kind {
        DomainKind::Toy => ToyProblem::FIELDS,
        DomainKind::PandaShelf => PandaProblem::FIELDS,
        DomainKind::Pusht => PushTProblem::FIELDS,
    }
}

/// `Ok` when `field` is not a field of another domain's spec than `kind`'s (a field of no
/// spec at all is [`Problem::from_json`]'s to refuse): [`FieldError::OtherDomain`] names the
/// domains it belongs to.
pub fn check_owner(kind: DomainKind, field: &str) -> Result<(), FieldError> {
    if fields(kind).contains(&field) {
        return Ok(());
    }
    let owners: Vec<DomainKind> = DomainKind::ALL
        .into_iter()
        .filter(|k| fields(*k).contains(&field))
        .collect();
    // The field's name as the owner's spec spells it (a `&'static str`).
    match owners
        .first()
        .and_then(|k| fields(*k).iter().find(|f| **f == field))
    {
        Some(field) => Err(FieldError::OtherDomain {
            field,
            domains: owners,
            domain: kind,
        }),
        None => Ok(()),
    }
}

impl From<ToyProblem> for Problem {
    fn from(s: ToyProblem) -> Self {
        Problem::Toy(s)
    }
}

impl From<PandaProblem> for Problem {
    fn from(s: PandaProblem) -> Self {
        Problem::PandaShelf(s)
    }
}

impl From<PushTProblem> for Problem {
    fn from(s: PushTProblem) -> Self {
        Problem::Pusht(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each kind's action and state lengths are its problems' own.
    #[test]
    fn each_kind_knows_its_action_and_state_lengths() {
        struct Dims;
        impl ProblemVisitor for Dims {
            type Out = (usize, usize);
            fn visit<S: ProblemSpec>(self, _: &S, d: &S::Domain) -> (usize, usize) {
                use crate::domain::Domain;
                (d.action_dim(), d.state_to_vec(&d.start()).len())
            }
        }
        let cache = ProblemCache::default();
        for kind in DomainKind::ALL {
            let got = Problem::default_for(kind).visit(&cache, Dims).unwrap();
            assert_eq!(got, (kind.action_dim(), kind.state_dim()), "{kind}");
        }
    }

    /// Each spec's `FIELDS` are exactly the keys of its serde form.
    #[test]
    fn fields_match_the_serde_form() {
        fn keys<S: ProblemSpec>(full: S) -> Vec<String> {
            let mut k: Vec<String> = serde_json::to_value(full)
                .unwrap()
                .as_object()
                .unwrap()
                .keys()
                .cloned()
                .collect();
            k.sort();
            k
        }
        fn sorted(f: &[&str]) -> Vec<String> {
            let mut v: Vec<String> = f.iter().map(|s| s.to_string()).collect();
            v.sort();
            v
        }
        use crate::domain::spec::HandCritic;
        let toy = ToyProblem {
            toy: Some(crate::domain::toy::ToyConfig::open_field()),
            hand_critic: Some(HandCritic::Field),
        };
        assert_eq!(keys(toy), sorted(ToyProblem::FIELDS));
        let panda = PandaProblem {
            instance: Some(1),
            scene: Some(Default::default()),
            goal: Some([0.5, 0.0, 0.5]),
            hand_critic: Some(HandCritic::Field),
        };
        assert_eq!(keys(panda), sorted(PandaProblem::FIELDS));
        let pusht = PushTProblem {
            instance: Some(1),
            variant: Some(crate::domain::pusht::Variant::Random),
            instance_seed: Some(2),
            pusht: Some(crate::domain::pusht::instance(
                crate::domain::pusht::Variant::Fixed,
                0,
            )),
            success: Some(Default::default()),
        };
        assert_eq!(keys(pusht), sorted(PushTProblem::FIELDS));
        for k in DomainKind::ALL {
            assert_eq!(Problem::default_for(k).kind(), k);
        }
    }

    /// A field of another domain is refused by name; unknown fields by serde; the tag read.
    #[test]
    fn from_json_names_the_field_and_its_domains() {
        let obj = |s: &str| -> Map<String, Value> { serde_json::from_str(s).unwrap() };
        match Problem::from_json(obj(r#"{"domain": "toy", "variant": "random"}"#)) {
            Err(SpecError::Field(FieldError::OtherDomain {
                field,
                domains,
                domain,
            })) => {
                assert_eq!(field, "variant");
                assert_eq!(domains, vec![DomainKind::Pusht]);
                assert_eq!(domain, DomainKind::Toy);
            }
            other => panic!("{other:?}"),
        }
        let e = Problem::from_json(obj(r#"{"domain": "pusht", "hand_critic": "field"}"#))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "`hand_critic` applies to toy and panda-shelf requests, not pusht"
        );
        let e = Problem::from_json(obj(r#"{"domain": "toy", "wings": 2}"#)).unwrap_err();
        assert!(e.to_string().contains("unknown field `wings`"), "{e}");
        let e = Problem::from_json(obj(r#"{"domain": "mars"}"#)).unwrap_err();
        assert!(e.to_string().contains("unknown domain `mars`"), "{e}");
        let e = Problem::from_json(obj(r#"{"instance": 3}"#)).unwrap_err();
        assert!(e.to_string().contains("missing field `domain`"), "{e}");
        // Null fields are fields not given, on every domain (the old flat form wrote them all).
        let all_null = r#"{"instance": null, "variant": null, "instance_seed": null,
            "scene": null, "goal": null, "toy": null, "pusht": null, "success": null,
            "hand_critic": null"#;
        for k in DomainKind::ALL {
            let p = Problem::from_json(obj(&format!(r#"{all_null}, "domain": "{k}"}}"#)));
            assert_eq!(p.unwrap(), Problem::default_for(k), "{k}");
        }
        let p = Problem::from_json(obj(r#"{"domain": "pusht", "instance": 3}"#)).unwrap();
        assert_eq!(
            p,
            Problem::Pusht(PushTProblem {
                instance: Some(3),
                ..Default::default()
            })
        );
        // And back: the same object.
        assert_eq!(
            serde_json::to_value(&p).unwrap(),
            serde_json::json!({"domain": "pusht", "instance": 3})
        );
    }
}
