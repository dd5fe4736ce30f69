//! A fixed-capacity replay buffer of transitions, stored as flat `f32` arrays (a ring).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::io::{Read, Write};
use std::path::Path;

/// One transition as the learner sees it (observations already normalised, reward shaped and
/// scaled).
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// Observation.
    pub obs: Vec<f32>,
    /// Action.
    pub action: Vec<f32>,
    /// Reward.
    pub reward: f32,
    /// Next observation.
    pub next_obs: Vec<f32>,
    /// 1 when the episode terminated here (goal or collision), 0 otherwise (a time-limit
    /// truncation is not a termination: the learner bootstraps through it).
    pub terminal: f32,
}

/// A sampled minibatch, row-major.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Rows.
    pub len: usize,
    /// `[len][obs]`.
    pub obs: Vec<f32>,
    /// `[len][act]`.
    pub action: Vec<f32>,
    /// `[len]`.
    pub reward: Vec<f32>,
    /// `[len][obs]`.
    pub next_obs: Vec<f32>,
    /// `[len]`.
    pub terminal: Vec<f32>,
    /// How many of the first rows are demonstrations (the behaviour-cloning term's rows).
    pub demo: usize,
}

impl Batch {
    /// `demo` (its rows counted as demonstrations) followed by `online`.
    pub fn concat(demo: Batch, online: Batch) -> Batch {
        let mut b = demo;
        b.demo = b.len;
        b.len += online.len;
        b.obs.extend(online.obs);
        b.action.extend(online.action);
        b.reward.extend(online.reward);
        b.next_obs.extend(online.next_obs);
        b.terminal.extend(online.terminal);
        b
    }
}

/// The buffer.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminal: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer (`capacity` must be positive).
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        ReplayBuffer {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            terminal: vec![0.0; capacity],
        }
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Adds one transition, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transition) {
        let (o, a, i) = (self.obs_dim, self.act_dim, self.next);
        assert_eq!(t.obs.len(), o, "observation length");
        assert_eq!(t.action.len(), a, "action length");
        self.obs[i * o..(i + 1) * o].copy_from_slice(&t.obs);
        self.action[i * a..(i + 1) * a].copy_from_slice(&t.action);
        self.reward[i] = t.reward;
        self.next_obs[i * o..(i + 1) * o].copy_from_slice(&t.next_obs);
        self.terminal[i] = t.terminal;
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Transition `i` (0 = the oldest stored).
    pub fn get(&self, i: usize) -> Transition {
        assert!(i < self.len);
        let j = if self.len < self.capacity {
            i
        } else {
            (self.next + i) % self.capacity
        };
        let (o, a) = (self.obs_dim, self.act_dim);
        Transition {
            obs: self.obs[j * o..(j + 1) * o].to_vec(),
            action: self.action[j * a..(j + 1) * a].to_vec(),
            reward: self.reward[j],
            next_obs: self.next_obs[j * o..(j + 1) * o].to_vec(),
            terminal: self.terminal[j],
        }
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut ChaCha8Rng) -> Batch {
        assert!(self.len > 0, "sampling an empty buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut b = Batch {
            len: n,
            obs: Vec::with_capacity(n * o),
            action: Vec::with_capacity(n * a),
            reward: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * o),
            terminal: Vec::with_capacity(n),
            demo: 0,
        };
        for _ in 0..n {
            let j = rng.random_range(0..self.len);
            b.obs.extend_from_slice(&self.obs[j * o..(j + 1) * o]);
            b.action.extend_from_slice(&self.action[j * a..(j + 1) * a]);
            b.reward.push(self.reward[j]);
            b.next_obs
                .extend_from_slice(&self.next_obs[j * o..(j + 1) * o]);
            b.terminal.push(self.terminal[j]);
        }
        b
    }

    /// Writes the buffer (little-endian header and arrays) for a resumable checkpoint.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        f.write_all(b"PACHSRB1")?;
        for v in [
            self.obs_dim,
            self.act_dim,
            self.capacity,
            self.len,
            self.next,
        ] {
            f.write_all(&(v as u64).to_le_bytes())?;
        }
        for arr in [
            &self.obs,
            &self.action,
            &self.reward,
            &self.next_obs,
            &self.terminal,
        ] {
            for v in arr.iter() {
                f.write_all(&v.to_le_bytes())?;
            }
        }
        f.flush()
    }

    /// Reads a buffer written by [`ReplayBuffer::save`]; its dimensions must match.
    pub fn load(path: &Path, obs_dim: usize, act_dim: usize) -> std::io::Result<Self> {
        let bad = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidData, m);
        let mut bytes = Vec::new();
        std::fs::File::open(path)?.read_to_end(&mut bytes)?;
        if bytes.len() < 48 || &bytes[..8] != b"PACHSRB1" {
            return Err(bad(format!("{} is not a replay buffer", path.display())));
        }
        let word = |i: usize| {
            u64::from_le_bytes(bytes[8 + 8 * i..16 + 8 * i].try_into().expect("8 bytes")) as usize
        };
        let (o, a, cap, len, next) = (word(0), word(1), word(2), word(3), word(4));
        if o != obs_dim || a != act_dim || len > cap || next >= cap.max(1) {
            return Err(bad(format!(
                "replay buffer dims obs {o} act {a} (expected {obs_dim}, {act_dim}) or counters are wrong"
            )));
        }
        let total = cap * (2 * o + a + 2);
        if bytes.len() != 48 + 4 * total {
            return Err(bad("replay buffer is truncated".into()));
        }
        let mut vals = bytes[48..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        let mut take = |n: usize| -> Vec<f32> { vals.by_ref().take(n).collect() };
        Ok(ReplayBuffer {
            obs_dim: o,
            act_dim: a,
            capacity: cap,
            len,
            next,
            obs: take(cap * o),
            action: take(cap * a),
            reward: take(cap),
            next_obs: take(cap * o),
            terminal: take(cap),
        })
    }
}
