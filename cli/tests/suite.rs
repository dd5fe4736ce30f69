//! Integration tests of the `pachs` binary as a user runs it (the command line, the HTTP
//! service on 127.0.0.1, the ManiSkill bridge, the recipes that rebuild the shipped models) and
//! of the experiment runner (suites, reports, closed-loop episodes, reliability benches).
//!
//! One test binary (it links Burn, rapier and the rest once); each module is one file of
//! `tests/`. The binary runs from the repository root (`common::bin`).

mod common;

mod cli;
mod closed_loop;
mod experiments;
mod maniskill;
mod models;
mod panda;
mod pusht;
mod pytorch;
mod recipe;
mod reliability;
mod serve;
mod shipped;
