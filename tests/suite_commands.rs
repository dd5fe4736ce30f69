//! Integration tests, the `pachs` binary as a user runs it: the command line, the HTTP service on 127.0.0.1, the ManiSkill bridge, and the recipes that rebuild the shipped models.
//!
//! One test binary per group (each links Burn, rapier and the rest once); each module is one
//! file of `tests/`.

mod common;

mod cli;
mod maniskill;
mod recipe;
mod serve;
