//! `pachs recipe`: rebuild a shipped model from the repository alone.
//!
//! A recipe (`recipes/*.json`, [`Recipe`]) is an ordered list of `pachs` command lines, each
//! with the paths it reads and writes, all relative to the repository's root.
//! `pachs recipe check` is the dry run: every path a step reads must be tracked in git or
//! written by an earlier step of the same recipe, every path it writes must lie under the
//! recipe's run directory (never `weights/`), and the paths its command line names (flags'
//! paths, a training config's `demos` and `init`) must be among its declared reads and writes,
//! so that the declarations cannot leave an input out. `pachs recipe run` runs the steps in
//! order as subprocesses of this binary, in the repository's root, and records after each one
//! how far it got (`RUN_DIR/recipe_state.json`), so an interrupted run goes on where it
//! stopped. `pachs recipe set-card` edits a model card (search settings chosen after training,
//! an ensemble's members): the one thing the shipped models' history did by hand.

//!
//! Files: this one (the command, the recipe format, the step list), `recipe/check.rs` (the dry
//! run), `recipe/run.rs` (running and resuming), `recipe/card.rs` (`set-card`).

mod card;
mod check;
mod run;

pub use check::{check, Checkout};

use clap::{Args, Subcommand};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The `format` line of a recipe this build reads.
pub const FORMAT: &str = "pachs-recipe 1";
/// `pachs recipe ...`.
#[derive(Subcommand, Debug)]
pub enum RecipeCommand {
    /// Dry run: parse each recipe, check that every path a step reads is tracked in git or
    /// written by an earlier step and that every write lies under the recipe's run directory,
    /// and print the step list; exit 2 naming the step and the path otherwise.
    Check(CheckArgs),
    /// Run a recipe's steps in order (subprocesses of this binary, in the repository's root);
    /// resumable: without --from-step it starts after the last step that finished.
    Run(RunArgs),
    /// Set fields of a model card (`search.std_scale=10`, `search.ensemble=["a.safetensors"]`):
    /// the card must still load, with its ensemble's members, afterwards.
    SetCard(SetCardArgs),
}

/// Flags of `pachs recipe check`.
#[derive(Args, Debug)]
pub struct CheckArgs {
    /// Recipe files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

/// Flags of `pachs recipe run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// The recipe file.
    pub file: PathBuf,
    /// Run from this step (1-based) on, whatever the run directory's state says.
    #[arg(long)]
    pub from_step: Option<usize>,
    /// Stop after this step (default: the last).
    #[arg(long)]
    pub to_step: Option<usize>,
}

/// Flags of `pachs recipe set-card`.
#[derive(Args, Debug)]
pub struct SetCardArgs {
    /// The model card (`NAME.json`, or its `NAME.safetensors`).
    pub card: PathBuf,
    /// `KEY=VALUE`: a dotted key into the card and a JSON value (text that is not JSON is a
    /// string).
    #[arg(long = "set", required = true, value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// A recipe file (`recipes/*.json`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// [`FORMAT`].
    pub format: String,
    /// The model it rebuilds.
    pub model: String,
    /// The shipped files it rebuilds, each with the path the recipe writes it to.
    pub rebuilds: BTreeMap<String, String>,
    /// The folder every step writes under (never `weights/`).
    pub run_dir: String,
    /// What a run costs.
    pub cost: String,
    /// What is and is not repeatable bit for bit.
    pub determinism: String,
    /// How the rebuilt model relates to the shipped one (what could not be recovered).
    #[serde(default)]
    pub notes: Vec<String>,
    /// The steps, in order.
    pub steps: Vec<Step>,
}

/// One step of a recipe: a `pachs` command line and the paths it reads and writes.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// A short name.
    pub name: String,
    /// The command line without the program name (`["demos", "--domain", ...]`).
    pub args: Vec<String>,
    /// Paths it reads: each tracked in git or written by an earlier step.
    #[serde(default)]
    pub reads: Vec<String>,
    /// Paths it writes: each under the run directory.
    #[serde(default)]
    pub writes: Vec<String>,
    /// The historic step it reconstructs and what that made (free-form).
    #[serde(default)]
    pub note: Option<String>,
}

/// Reads and parses a recipe file (its steps are checked by [`check`]).
pub fn load(path: &Path) -> Result<Recipe, String> {
    let recipe: Recipe = super::read_json(path, "recipe")?;
    if recipe.format != FORMAT {
        return Err(format!(
            "{}: format `{}`, this build reads `{FORMAT}`",
            path.display(),
            recipe.format
        ));
    }
    Ok(recipe)
}

/// A command line as a shell would take it back (arguments with spaces or quotes quoted).
fn shell_line(args: &[String]) -> String {
    let quote = |a: &String| {
        if a.is_empty()
            || a.contains(|c: char| c.is_whitespace() || "'\"$\\[]{}*?;&|<>".contains(c))
        {
            format!("'{}'", a.replace('\'', r"'\''"))
        } else {
            a.clone()
        }
    };
    std::iter::once("pachs".to_string())
        .chain(args.iter().map(quote))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Prints a checked recipe's summary and step list.
fn print_steps(file: &Path, recipe: &Recipe) {
    // The weights files; their cards, logs and curves go with them.
    let weights: Vec<&str> = recipe
        .rebuilds
        .keys()
        .map(String::as_str)
        .filter(|k| k.ends_with(".safetensors"))
        .collect();
    println!(
        "{}: ok: `{}` rebuilds {} ({} files with cards, logs and curves) in {} steps under {}",
        file.display(),
        recipe.model,
        weights.join(", "),
        recipe.rebuilds.len(),
        recipe.steps.len(),
        recipe.run_dir,
    );
    println!("  cost: {}", recipe.cost);
    for (i, s) in recipe.steps.iter().enumerate() {
        println!("  {:>2}. {}", i + 1, s.name);
        println!("      {}", shell_line(&s.args));
    }
}

/// Runs `pachs recipe`.
pub fn recipe_cmd(c: &RecipeCommand) -> Result<(), String> {
    match c {
        RecipeCommand::Check(a) => check_cmd(a),
        RecipeCommand::Run(a) => run::run_cmd(a),
        RecipeCommand::SetCard(a) => card::set_card_cmd(a),
    }
}

/// `pachs recipe check`: every file checked, the passing ones listed, the failures together.
fn check_cmd(a: &CheckArgs) -> Result<(), String> {
    let co = Checkout::find()?;
    let mut failures = Vec::new();
    for file in &a.files {
        match load(file).and_then(|r| {
            check(&r, &co)
                .map(|()| r)
                .map_err(|e| format!("{}: {e}", file.display()))
        }) {
            Ok(r) => print_steps(file, &r),
            Err(e) => failures.push(e),
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(failures.join("\nerror: "))
    }
}
