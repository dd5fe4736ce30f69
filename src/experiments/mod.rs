//! Suites that run the algorithms side by side: one entry point per algorithm name, JSON
//! reports, and the benchmarks behind `pachs bench`.

pub mod closed_loop;
pub mod reliability;
pub mod report;
pub mod suite;
pub mod svg;
pub mod threads;

// The algorithm registry is `crate::search::algorithm`; the JSON of one search,
// `crate::search::report`.
