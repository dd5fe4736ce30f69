use pachs::domain::panda::proposer::PandaHandProposer;
use pachs::domain::panda::shelf::{test_set, ShelfConfig};
use pachs::domain::panda::kinematics::tcp_position;
use pachs::domain::panda::{PandaConfig, PandaDomain};
use pachs::domain::Domain;
use pachs::experiments::{run_algorithm, AlgoParams, Algorithm};
use pachs::policy::Locked;
use pachs::search::Budget;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(10);
    let w: f64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(5.0);
    let cpm: f64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(2.0);
    let shelf = ShelfConfig::default();
    println!("neutral tcp {:?}", tcp_position(&test_set(&shelf, 1)[0].start));
    let (mut se, mut sp) = (0, 0);
    for inst in test_set(&shelf, n) {
        let cfg = PandaConfig { cost_per_metre: cpm, ..PandaConfig::default() };
        let d = PandaDomain::new(shelf.scene(), inst.start, inst.goal, cfg.clone()).unwrap();
        let p = Locked::new(PandaHandProposer::for_domain(&d));
        let e = run_algorithm(Algorithm::Epase, &AlgoParams { threads: 2, w, ..AlgoParams::default() }, &d, &p, &Budget::edges(100_000)).unwrap();
        let pw: f64 = std::env::var("PW").ok().map(|s| s.parse().unwrap()).unwrap_or(2.0);
        let pa = run_algorithm(Algorithm::Pachs, &AlgoParams { threads: 2, w: pw, ..AlgoParams::default() }, &d, &p, &Budget::edges(100_000)).unwrap();
        se += e.outcome.is_solved() as u32; sp += pa.outcome.is_solved() as u32;
        println!("{} cell {} goal {:.2?}: epase {:?} {} edges d={:.3} {:.2}s | pachs {:?} {} edges d={:.3}", inst.id, inst.cell, inst.goal, e.outcome.status(), e.stats.edges_evaluated, d.distance_to_goal(e.outcome.plan().last()), e.stats.wall_time_s, pa.outcome.status(), pa.stats.edges_evaluated, d.distance_to_goal(pa.outcome.plan().last()));
    }
    println!("epase {se}/{n}, pachs {sp}/{n}");
}
