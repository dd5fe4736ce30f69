//! `cargo bench --bench threads`: the same measurement as `pachs bench threads --json`.
fn main() {
    let report = pachs_cli::experiments::threads::run(&Default::default(), |m| eprintln!("{m}"));
    println!(
        "{}",
        serde_json::to_string_pretty(&report).expect("report serialises")
    );
}
