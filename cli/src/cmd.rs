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

/// Reads the JSON file `path` as a `T`; the errors name the file and what it was to be
/// (`what`: "toy config", "recipe", ...): "cannot read {path}: ..." and "malformed {what}
/// {path}: ...".
pub fn read_json<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    what: &str,
) -> Result<T, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("malformed {what} {}: {e}", path.display()))
}
