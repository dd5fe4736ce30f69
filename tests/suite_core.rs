//! Integration tests, the library without trained models: the algorithms and their properties, the engine's stopping rules, bad input, the domains, the Planner, property/mutation/stress tests, execution worlds.
//!
//! One test binary per group (each links Burn, rapier and the rest once); each module is one
//! file of `tests/`.

mod common;

mod algorithms;
mod bad_input;
mod panda;
mod planner;
mod pusht;
mod search_engine;
mod toy_domain;
