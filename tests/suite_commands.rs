//! Integration tests, the `pachs` binary as a user runs it: the command line, the HTTP service on 127.0.0.1, and the ManiSkill bridge.
//!
//! One test binary per group (each links Burn, rapier and the rest once); each module is one
//! file of `tests/`.

mod common;

mod cli;
mod maniskill;
mod serve;
