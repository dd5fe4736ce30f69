use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::{test_set, PushTDomain, Variant};
use pachs::experiments::{run_algorithm, AlgoParams, Algorithm};
use pachs::policy::Locked;
use pachs::search::Budget;
use pachs::domain::Domain;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(10);
    let w: f64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(2.0);
    let budget: u64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(20000);
    let variant: Variant = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(Variant::Fixed);
    let mut tot = std::collections::BTreeMap::new();
    for (i, cfg) in test_set(variant, n).into_iter().enumerate() {
        let d = PushTDomain::new(cfg.clone()).unwrap();
        let p = Locked::new(PushTHandProposer::new(&cfg));
        let mut line = format!("{i}: start overlap {:.2}", d.overlap(&d.start()));
        for algo in [Algorithm::SingleRollout, Algorithm::Pachs, Algorithm::Epase] {
            let r = run_algorithm(algo, &AlgoParams { threads: 2, w, horizon: 400, ..AlgoParams::default() }, &d, &p, &Budget::edges(budget)).unwrap();
            let last = r.outcome.plan().last();
            line += &format!(" | {} {:?} {} edges ov {:.2} {:.2}s", algo.name(), r.outcome.status(), r.stats.edges_evaluated, d.overlap(last), r.stats.wall_time_s);
            *tot.entry(algo.name()).or_insert(0) += r.outcome.is_solved() as u32;
        }
        println!("{line}");
    }
    println!("{tot:?}");
}
