//! Demonstrations: solved search plans turned into transitions the learner trains on.
//!
//! Search-distilled training (see [`super`]) runs a search (PACHS with the current networks, or
//! with a hand-made proposer to bootstrap) on training instances and keeps the solved plans.
//! A plan is replayed through its domain edge by edge, so every demonstration step is a real
//! transition of the domain: raw observation, action, the domain's own edge cost, raw next
//! observation, and whether the next state is the goal.
//!
//! Costs are stored unshaped and observations unnormalised: the trainer recomputes rewards with
//! its own shaping, step cost and reward scale, so one file serves every training config of the
//! same domain and observation layout.
//!
//! ## File format (`pachs-demos`, version 1)
//!
//! One [safetensors](https://github.com/huggingface/safetensors) file. Metadata (strings):
//! `format = "pachs-demos"`, `version = "1"`, `domain`, `observation_layout`,
//! `observation_version`, `episodes`, and free-form `source`. Tensors, `N` steps:
//!
//! | name | dtype | shape |
//! |---|---|---|
//! | `obs` | F32 | `[N, obs_dim]` |
//! | `action` | F32 | `[N, act_dim]` |
//! | `cost` | F32 | `[N]` |
//! | `next_obs` | F32 | `[N, obs_dim]` |
//! | `terminal` | F32 | `[N]` (1 where the next state is the goal, else 0) |
//! | `episode` | U32 | `[N]` (the plan each step belongs to, 0-based, non-decreasing) |
//!
//! A file that is not one, is truncated, holds non-finite values, or is of another domain or
//! observation layout is a typed [`DemoError`]. [`Demos::save`] checks everything before it
//! writes and writes through a temporary file, so a refused save leaves nothing behind and a
//! failed one never leaves a half-written file under the target name.

use crate::domain::Domain;
use crate::search::Plan;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;

/// The format name in the metadata.
pub const DEMO_FORMAT: &str = "pachs-demos";
/// The format version this code reads and writes.
pub const DEMO_VERSION: u32 = 1;

/// What can be wrong with a demonstration file or set.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DemoError {
    /// Reading or writing failed.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The reason.
        reason: String,
    },
    /// Not a demonstration file of this version (or not safetensors at all, or truncated).
    #[error("not a pachs-demos v1 file: {0}")]
    Format(String),
    /// Tensors of the wrong shape or dtype, or missing.
    #[error("demonstration tensors: {0}")]
    Shape(String),
    /// A NaN or infinity.
    #[error("demonstrations hold a non-finite value in `{tensor}` at element {index}")]
    NonFinite {
        /// The tensor.
        tensor: &'static str,
        /// The flat index.
        index: usize,
    },
    /// Made for another domain or observation layout than the one asked for.
    #[error("demonstrations are for {found}, expected {expected}")]
    Mismatch {
        /// What the caller needs.
        expected: String,
        /// What the file holds.
        found: String,
    },
}

/// A set of demonstration transitions of one domain and observation layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Demos {
    /// Domain name.
    pub domain: String,
    /// Observation layout name.
    pub observation_layout: String,
    /// Observation layout version.
    pub observation_version: u32,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Where they came from (free-form).
    pub source: String,
    /// `[N, obs_dim]` raw observations.
    pub obs: Vec<f32>,
    /// `[N, act_dim]` actions.
    pub action: Vec<f32>,
    /// `[N]` the domain's edge costs.
    pub cost: Vec<f32>,
    /// `[N, obs_dim]` raw next observations.
    pub next_obs: Vec<f32>,
    /// `[N]` 1 where the next state is the goal.
    pub terminal: Vec<f32>,
    /// `[N]` plan index of each step.
    pub episode: Vec<u32>,
}

impl Demos {
    /// An empty set.
    pub fn new(
        domain: &str,
        layout: (String, u32),
        obs_dim: usize,
        act_dim: usize,
        source: &str,
    ) -> Self {
        Demos {
            domain: domain.into(),
            observation_layout: layout.0,
            observation_version: layout.1,
            obs_dim,
            act_dim,
            source: source.into(),
            obs: Vec::new(),
            action: Vec::new(),
            cost: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
            episode: Vec::new(),
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.cost.len()
    }

    /// Whether none.
    pub fn is_empty(&self) -> bool {
        self.cost.is_empty()
    }

    /// Plans held.
    pub fn episodes(&self) -> u32 {
        self.episode.last().map_or(0, |e| e + 1)
    }

    /// The `i`-th step: raw observation, action, cost, raw next observation, terminal.
    pub fn step(&self, i: usize) -> (&[f32], &[f32], f32, &[f32], bool) {
        let (o, a) = (self.obs_dim, self.act_dim);
        (
            &self.obs[i * o..(i + 1) * o],
            &self.action[i * a..(i + 1) * a],
            self.cost[i],
            &self.next_obs[i * o..(i + 1) * o],
            self.terminal[i] > 0.5,
        )
    }

    /// Appends a solved plan of `domain`, replayed edge by edge (the replay must reproduce the
    /// plan: every edge valid, the recorded costs, the goal at the end). Returns the steps added.
    pub fn push_plan<D: Domain>(
        &mut self,
        domain: &D,
        plan: &Plan<D::State>,
    ) -> Result<usize, DemoError> {
        if domain.observation_dim() != self.obs_dim || domain.action_dim() != self.act_dim {
            return Err(DemoError::Mismatch {
                expected: format!("obs {} / act {}", self.obs_dim, self.act_dim),
                found: format!(
                    "domain `{}` with obs {} / act {}",
                    domain.name(),
                    domain.observation_dim(),
                    domain.action_dim()
                ),
            });
        }
        crate::search::verify_plan(domain, plan)
            .map_err(|e| DemoError::Shape(format!("plan does not replay: {e}")))?;
        let ep = self.episodes();
        let mut state = plan.states[0].clone();
        let (mut o, mut o2) = (Vec::new(), Vec::new());
        let n = plan.actions.len();
        for (i, a) in plan.actions.iter().enumerate() {
            let t = domain.evaluate(&state, a);
            domain.observe(&state, &mut o);
            domain.observe(&t.next, &mut o2);
            self.obs.extend_from_slice(&o);
            self.action.extend_from_slice(a);
            self.cost.push(t.cost as f32);
            self.next_obs.extend_from_slice(&o2);
            self.terminal
                .push(if i + 1 == n && domain.is_goal(&t.next) {
                    1.0
                } else {
                    0.0
                });
            self.episode.push(ep);
            state = t.next;
        }
        Ok(n)
    }

    /// Appends another set of the same domain and layout.
    pub fn extend(&mut self, other: &Demos) -> Result<(), DemoError> {
        other.check_matches(
            &self.domain,
            (&self.observation_layout, self.observation_version),
        )?;
        let base = self.episodes();
        self.obs.extend_from_slice(&other.obs);
        self.action.extend_from_slice(&other.action);
        self.cost.extend_from_slice(&other.cost);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.terminal.extend_from_slice(&other.terminal);
        self.episode.extend(other.episode.iter().map(|e| e + base));
        Ok(())
    }

    /// Checks shapes, finiteness and episode order.
    pub fn check(&self) -> Result<(), DemoError> {
        let n = self.cost.len();
        let (o, a) = (self.obs_dim, self.act_dim);
        if o == 0 || a == 0 {
            return Err(DemoError::Shape(
                "obs_dim and act_dim must be positive".into(),
            ));
        }
        let sizes = [
            ("obs", self.obs.len(), n * o),
            ("action", self.action.len(), n * a),
            ("next_obs", self.next_obs.len(), n * o),
            ("terminal", self.terminal.len(), n),
            ("episode", self.episode.len(), n),
        ];
        for (name, got, want) in sizes {
            if got != want {
                return Err(DemoError::Shape(format!(
                    "`{name}` holds {got} values, expected {want} for {n} steps"
                )));
            }
        }
        for (name, v) in [
            ("obs", &self.obs),
            ("action", &self.action),
            ("cost", &self.cost),
            ("next_obs", &self.next_obs),
            ("terminal", &self.terminal),
        ] {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(DemoError::NonFinite {
                    tensor: name,
                    index,
                });
            }
        }
        if let Some(i) = self.cost.iter().position(|c| *c < 0.0) {
            return Err(DemoError::Shape(format!("negative cost at step {i}")));
        }
        if self.episode.windows(2).any(|w| w[1] < w[0]) {
            return Err(DemoError::Shape("episode indices decrease".into()));
        }
        Ok(())
    }

    /// Fails unless these are demonstrations of `domain` with observation layout `layout`.
    pub fn check_matches(&self, domain: &str, layout: (&str, u32)) -> Result<(), DemoError> {
        if self.domain != domain
            || self.observation_layout != layout.0
            || self.observation_version != layout.1
        {
            return Err(DemoError::Mismatch {
                expected: format!(
                    "domain `{domain}`, observation layout `{}` v{}",
                    layout.0, layout.1
                ),
                found: format!(
                    "domain `{}`, observation layout `{}` v{}",
                    self.domain, self.observation_layout, self.observation_version
                ),
            });
        }
        Ok(())
    }

    /// The file's bytes (after [`Demos::check`]).
    pub fn to_bytes(&self) -> Result<Vec<u8>, DemoError> {
        self.check()?;
        let n = self.len();
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let bufs: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            ("obs", Dtype::F32, vec![n, self.obs_dim], f32s(&self.obs)),
            (
                "action",
                Dtype::F32,
                vec![n, self.act_dim],
                f32s(&self.action),
            ),
            ("cost", Dtype::F32, vec![n], f32s(&self.cost)),
            (
                "next_obs",
                Dtype::F32,
                vec![n, self.obs_dim],
                f32s(&self.next_obs),
            ),
            ("terminal", Dtype::F32, vec![n], f32s(&self.terminal)),
            (
                "episode",
                Dtype::U32,
                vec![n],
                self.episode.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ),
        ];
        let views: Vec<(String, TensorView<'_>)> = bufs
            .iter()
            .map(|(k, d, s, b)| {
                (
                    k.to_string(),
                    TensorView::new(*d, s.clone(), b).expect("consistent view"),
                )
            })
            .collect();
        let meta: HashMap<String, String> = [
            ("format", DEMO_FORMAT.to_string()),
            ("version", DEMO_VERSION.to_string()),
            ("domain", self.domain.clone()),
            ("observation_layout", self.observation_layout.clone()),
            ("observation_version", self.observation_version.to_string()),
            ("episodes", self.episodes().to_string()),
            ("source", self.source.clone()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        safetensors::tensor::serialize(views, Some(meta))
            .map_err(|e| DemoError::Format(e.to_string()))
    }

    /// Writes the set to `path` (checked first; through a temporary file renamed into place).
    pub fn save(&self, path: &Path) -> Result<(), DemoError> {
        let bytes = self.to_bytes()?;
        let io = |e: std::io::Error| DemoError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let tmp = path.with_extension("demos.tmp");
        std::fs::write(&tmp, &bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a set from bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Demos, DemoError> {
        let (_, meta) = SafeTensors::read_metadata(bytes)
            .map_err(|e| DemoError::Format(format!("not safetensors or truncated: {e}")))?;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| DemoError::Format(format!("not safetensors or truncated: {e}")))?;
        let md = meta
            .metadata()
            .clone()
            .ok_or(DemoError::Format("no metadata".into()))?;
        let get = |k: &str| {
            md.get(k)
                .cloned()
                .ok_or(DemoError::Format(format!("metadata has no `{k}`")))
        };
        if get("format")? != DEMO_FORMAT {
            return Err(DemoError::Format(format!("format is `{}`", get("format")?)));
        }
        if get("version")? != DEMO_VERSION.to_string() {
            return Err(DemoError::Format(format!(
                "version {} (this build reads {DEMO_VERSION})",
                get("version")?
            )));
        }
        let observation_version: u32 = get("observation_version")?
            .parse()
            .map_err(|e| DemoError::Format(format!("observation_version: {e}")))?;
        let tensor = |name: &str, dtype: Dtype, rank: usize| {
            let t = st
                .tensor(name)
                .map_err(|_| DemoError::Shape(format!("no tensor `{name}`")))?;
            if t.dtype() != dtype || t.shape().len() != rank {
                return Err(DemoError::Shape(format!(
                    "`{name}` is {:?} {:?}, expected {dtype:?} of rank {rank}",
                    t.dtype(),
                    t.shape()
                )));
            }
            Ok((t.shape().to_vec(), t.data().to_vec()))
        };
        let f32s = |b: &[u8]| {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect::<Vec<f32>>()
        };
        let (so, obs) = tensor("obs", Dtype::F32, 2)?;
        let (sa, action) = tensor("action", Dtype::F32, 2)?;
        let (_, cost) = tensor("cost", Dtype::F32, 1)?;
        let (sn, next_obs) = tensor("next_obs", Dtype::F32, 2)?;
        let (_, terminal) = tensor("terminal", Dtype::F32, 1)?;
        let (_, episode) = tensor("episode", Dtype::U32, 1)?;
        if sn != so {
            return Err(DemoError::Shape(format!(
                "`next_obs` is {sn:?}, `obs` {so:?}"
            )));
        }
        let d = Demos {
            domain: get("domain")?,
            observation_layout: get("observation_layout")?,
            observation_version,
            obs_dim: so[1],
            act_dim: sa[1],
            source: md.get("source").cloned().unwrap_or_default(),
            obs: f32s(&obs),
            action: f32s(&action),
            cost: f32s(&cost),
            next_obs: f32s(&next_obs),
            terminal: f32s(&terminal),
            episode: episode
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        };
        d.check()?;
        Ok(d)
    }

    /// Reads a set from `path`.
    pub fn load(path: &Path) -> Result<Demos, DemoError> {
        let bytes = std::fs::read(path).map_err(|e| DemoError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Demos::from_bytes(&bytes)
    }
}
