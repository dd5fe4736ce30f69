//! Several trained models as one proposer: each member's actor proposes a share of the `K`
//! actions, and the members' critics score them.
//!
//! Two models trained on the same task from different seeds or data fail on different
//! instances (on PushT's random goals, stage 5's and stage 7's PACHS solve 50 each and 65
//! between them, while two runs of one model solve 53 between them; docs/results.md): proposals from
//! both in one search reach states either would. The search sees one proposer, so nothing in
//! `search` changes and the dispatcher batches the members' calls together.
//!
//! Preconditions: at least one member; every member has the same observation and action
//! dimensions (checked by [`Ensemble::new`]).

use super::{PolicyError, Proposals, ProposeRequest, Proposer};
use serde::{Deserialize, Serialize};

/// How an ensemble's `Q(s, a)` is formed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnsembleQ {
    /// The mean of every member's cost-to-go for every action: each action is scored by all
    /// critics (one more critic pass per member and call).
    #[default]
    Mean,
    /// Each action keeps the cost-to-go of the member that proposed it. [`Proposer::q_values`]
    /// (given actions, no proposer) is then the first member's.
    Own,
}

/// Members proposing and scoring as one [`Proposer`]. See the module docs.
pub struct Ensemble {
    members: Vec<Box<dyn Proposer>>,
    q: EnsembleQ,
    name: String,
}

impl std::fmt::Debug for Ensemble {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ensemble")
            .field("name", &self.name)
            .field("q", &self.q)
            .finish()
    }
}

impl Ensemble {
    /// An ensemble of `members` (the first is the primary: it proposes first and, under
    /// [`EnsembleQ::Own`], scores given actions), named by the members' own names. Refused
    /// when empty or when the members' dimensions differ.
    pub fn new(members: Vec<Box<dyn Proposer>>, q: EnsembleQ) -> Result<Self, PolicyError> {
        let labels = members.iter().map(|m| m.name().to_string()).collect();
        Self::labelled(members, labels, q)
    }

    /// [`Ensemble::new`] with a label per member (a file name, say) for its name and errors.
    pub fn labelled(
        members: Vec<Box<dyn Proposer>>,
        labels: Vec<String>,
        q: EnsembleQ,
    ) -> Result<Self, PolicyError> {
        let Some(first) = members.first() else {
            return Err(PolicyError::InvalidOption(
                "an ensemble needs at least one member".into(),
            ));
        };
        if labels.len() != members.len() {
            return Err(PolicyError::InvalidOption(format!(
                "{} labels for {} ensemble members",
                labels.len(),
                members.len()
            )));
        }
        let (od, ad) = (first.observation_dim(), first.action_dim());
        for (i, m) in members.iter().enumerate().skip(1) {
            if m.observation_dim() != od || m.action_dim() != ad {
                return Err(PolicyError::Shape(format!(
                    "ensemble member {i} ({}) takes {} observation values and gives {} action values, member 0 ({}) {od} and {ad}",
                    labels[i],
                    m.observation_dim(),
                    m.action_dim(),
                    labels[0]
                )));
            }
        }
        let name = if members.len() == 1 {
            labels[0].clone()
        } else {
            format!(
                "ensemble of {} ({} Q): {}",
                members.len(),
                match q {
                    EnsembleQ::Mean => "mean",
                    EnsembleQ::Own => "own",
                },
                labels.join(", ")
            )
        };
        Ok(Ensemble { members, q, name })
    }

    /// Number of members.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Always `false` (an ensemble has at least one member); for symmetry with [`Self::len`].
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// How many of `k` actions member `m` proposes: `k / n`, the first `k % n` members one
    /// more (a member's share may be 0 when `k` is below the member count).
    pub fn share(&self, k: usize, m: usize) -> usize {
        let n = self.members.len();
        k / n + usize::from(m < k % n)
    }
}

/// Member `m`'s sampling seed for an observation seeded `seed`: the first member keeps the
/// seed (a one-member ensemble proposes exactly what its member does), the others draw other
/// noise: `seed ^ m * golden` through SplitMix64's finaliser. The search's own
/// `mix_seed(seed, round)` of progressive widening finalises `seed ^ (round * golden + C)`, so
/// a member's seed equals a widening round's only if `round * golden + C == m * golden`, which
/// no small `round` and `m` meet.
fn member_seed(seed: u64, m: usize) -> u64 {
    if m == 0 {
        seed
    } else {
        crate::util::splitmix_finalise(seed ^ (m as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }
}

impl Proposer for Ensemble {
    fn name(&self) -> &str {
        &self.name
    }
    fn observation_dim(&self) -> usize {
        self.members[0].observation_dim()
    }
    fn action_dim(&self) -> usize {
        self.members[0].action_dim()
    }
    /// Member `m` proposes [`Ensemble::share`] actions (its own mean first when
    /// `include_mean`), laid out member after member: action 0 is the first member's mean.
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let (b, k, ad) = (req.batch, req.k, self.action_dim());
        if req.seeds.len() != b {
            return Err(PolicyError::Shape(format!(
                "{} seeds for batch {b}",
                req.seeds.len()
            )));
        }
        let mut out = Proposals {
            batch: b,
            k,
            action_dim: ad,
            actions: vec![0.0; b * k * ad],
            q: vec![0.0; b * k],
        };
        let mut col = 0;
        for m in 0..self.members.len() {
            let km = self.share(k, m);
            if km == 0 {
                continue;
            }
            let seeds: Vec<u64> = req.seeds.iter().map(|&s| member_seed(s, m)).collect();
            let p = self.members[m].propose(&ProposeRequest {
                observations: req.observations,
                batch: b,
                k: km,
                include_mean: req.include_mean,
                seeds: &seeds,
            })?;
            p.check_shape(b, km, ad)?;
            for i in 0..b {
                for j in 0..km {
                    let dst = (i * k + col + j) * ad;
                    out.actions[dst..dst + ad].copy_from_slice(p.action(i, j));
                    out.q[i * k + col + j] = p.q(i, j);
                }
            }
            col += km;
        }
        if self.q == EnsembleQ::Mean && self.members.len() > 1 {
            out.q = self.q_values(req.observations, b, &out.actions, k)?;
        }
        Ok(out)
    }
    /// The mean of the members' cost-to-go ([`EnsembleQ::Mean`]) or the first member's
    /// ([`EnsembleQ::Own`]).
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        if self.q == EnsembleQ::Own {
            return self.members[0].q_values(observations, batch, actions, n);
        }
        let mut sum = vec![0.0f32; batch * n];
        for (i, m) in self.members.iter_mut().enumerate() {
            let q = m.q_values(observations, batch, actions, n)?;
            if q.len() != batch * n {
                return Err(PolicyError::Shape(format!(
                    "ensemble member {i} returned {} Q values, expected {}",
                    q.len(),
                    batch * n
                )));
            }
            for (s, v) in sum.iter_mut().zip(q) {
                *s += v;
            }
        }
        let inv = 1.0 / self.members.len() as f32;
        Ok(sum.into_iter().map(|s| s * inv).collect())
    }
}

impl<P: Proposer + ?Sized> Proposer for Box<P> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn observation_dim(&self) -> usize {
        (**self).observation_dim()
    }
    fn action_dim(&self) -> usize {
        (**self).action_dim()
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        (**self).propose(req)
    }
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        (**self).q_values(observations, batch, actions, n)
    }
}
