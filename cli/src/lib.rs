//! The `pachs` command line as a library: what `src/main.rs` dispatches to, and what the
//! integration tests in `tests/` call in-process.
//!
//! * [`cmd`]: one module per group of subcommands, each a thin layer over the `pachs` library
//!   (argument structs with clap's derive, and a function that runs them); the benches are
//!   [`cmd::bench`], one file per bench with its own `Args`;
//! * [`experiments`]: the experiment runner (the paper's suites, sharded and resumable, their
//!   reports and figures, closed-loop episodes, the threads and reliability benches);
//! * [`curves`]: a training log drawn as SVG;
//! * `load`: the HTTP load client of `pachs bench serve` (with the `serve` feature).
//!
//! The planning itself is the `pachs` crate's: this crate adds clap, indicatif, plotters and
//! the HTTP client, so that a controller embedding the planner builds none of them.

pub mod cmd;
pub mod curves;
pub mod experiments;
#[cfg(feature = "serve")]
pub mod load;
