//! The training log: its rows ([`LogRow`]) as CSV.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// One CSV row of the training log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    /// Transitions so far.
    pub step: u64,
    /// Gradient updates so far.
    pub updates: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Wall time, seconds (this process; a resumed run adds to the checkpoint's).
    pub wall_s: f64,
    /// Episodes per second over the last interval.
    pub episodes_per_s: f64,
    /// Updates per second over the last interval.
    pub updates_per_s: f64,
    /// Mean return (negated unshaped cost) of the last 100 episodes.
    pub recent_return: f64,
    /// Success rate of the last 100 episodes.
    pub recent_success: f64,
    /// Mean critic loss over the interval.
    pub q_loss: f64,
    /// Mean actor loss over the interval.
    pub actor_loss: f64,
    /// Temperature.
    pub alpha: f64,
    /// Policy entropy estimate.
    pub entropy: f64,
}

const HEADER: &str = "step,updates,episodes,wall_s,episodes_per_s,updates_per_s,recent_return,recent_success,q_loss,actor_loss,alpha,entropy";

/// Writes the whole log (rewritten each time: it is small).
pub fn write_csv(path: &Path, rows: &[LogRow]) -> std::io::Result<()> {
    let mut s = String::from(HEADER);
    s.push('\n');
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{:.1},{:.3},{:.2},{:.4},{:.4},{:.6},{:.6},{:.6},{:.4}\n",
            r.step,
            r.updates,
            r.episodes,
            r.wall_s,
            r.episodes_per_s,
            r.updates_per_s,
            r.recent_return,
            r.recent_success,
            r.q_loss,
            r.actor_loss,
            r.alpha,
            r.entropy
        ));
    }
    std::fs::write(path, s)
}

/// Reads a log written by [`write_csv`].
pub fn read_csv(path: &Path) -> std::io::Result<Vec<LogRow>> {
    let text = std::fs::read_to_string(path)?;
    let bad = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidData, m);
    let mut lines = text.lines();
    if lines.next() != Some(HEADER) {
        return Err(bad(format!("{}: not a training log", path.display())));
    }
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != 12 {
                return Err(bad(format!("bad log line `{l}`")));
            }
            let n = |i: usize| -> Result<f64, std::io::Error> {
                f[i].parse::<f64>()
                    .map_err(|e| bad(format!("bad field `{}`: {e}", f[i])))
            };
            Ok(LogRow {
                step: n(0)? as u64,
                updates: n(1)? as u64,
                episodes: n(2)? as u64,
                wall_s: n(3)?,
                episodes_per_s: n(4)?,
                updates_per_s: n(5)?,
                recent_return: n(6)?,
                recent_success: n(7)?,
                q_loss: n(8)?,
                actor_loss: n(9)?,
                alpha: n(10)?,
                entropy: n(11)?,
            })
        })
        .collect()
}
