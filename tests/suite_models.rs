//! Integration tests, trained models: weight files and cards, the shipped weights, ensembles, PyTorch checkpoints, training and search distillation, the fused kernel against flex.
//!
//! One test binary per group (each links Burn, rapier and the rest once); each module is one
//! file of `tests/`.

mod common;

mod distill;
mod ensemble;
mod fused;
mod models;
mod pytorch;
mod shipped;
mod train;
