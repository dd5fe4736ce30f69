//! The `pachs` command line, one module per group of subcommands; each is a thin layer over
//! the library (argument structs with clap's derive, and a function that runs them).

pub mod bench;
pub mod domains;
pub mod experiments;
pub mod inspect;
pub mod plan;
pub mod recipe;
pub mod reliability;
#[cfg(feature = "serve")]
pub mod serve;
pub mod train;
