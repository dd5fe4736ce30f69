//! The paper's experiments: suites that run the algorithms side by side (sharded, resumable),
//! their reports and figures, closed-loop episodes, and the threads and reliability benches
//! behind `pachs bench`. (The algorithms by name and a search's JSON are `pachs::search`'s.)

pub mod closed_loop;
pub mod reliability;
pub mod report;
pub mod suite;
pub mod threads;

// The algorithm registry is `pachs::search::algorithm`; the JSON of one search,
// `pachs::search::report`.
