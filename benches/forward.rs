//! Criterion benches of the networks behind the search (`cargo bench --bench forward`):
//!
//! * `actor_critic/<backend>/<states>`: one proposer call on `states` observations with K = 16
//!   samples each (actor forward, sampling, squashing, twin critic on every pair, one readback),
//!   throughput in (state, action) pairs; SAC shapes of the `bench inference` command
//!   (obs 20, act 7, 256-256-256). Backends: flex always; wgpu when built with
//!   `--features wgpu` and an adapter exists (on lavapipe these are CPU figures, not GPU ones).
//! * `dispatcher/direct` vs `dispatcher/dispatched`: a single-state request (K = 16) called on
//!   the proposer directly, and through the batching dispatcher from one client: the
//!   difference is the dispatcher's overhead per request.
//!
//! The bench binary uses mimalloc, as the `pachs` binary does (see `examples/matmul_probe.rs`).

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use pachs::policy::backend::{select, BackendChoice};
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::{SacConfig, SacModel};
use pachs::policy::{ProposeRequest, Proposer, ProposerHandle};
use std::time::Duration;

const K: usize = 16;
const STATES: [usize; 5] = [1, 8, 64, 256, 1024];

fn config() -> SacConfig {
    SacConfig {
        obs_dim: 20,
        act_dim: 7,
        actor_hidden: vec![256, 256, 256],
        critic_hidden: vec![256, 256, 256],
        ..SacConfig::default()
    }
}

fn proposer(choice: BackendChoice) -> Option<NetworkProposer> {
    let dev = select(choice).ok()?;
    let cfg = config();
    let model = SacModel::init(&cfg, &dev.device);
    Some(NetworkProposer::new(model, cfg, None, dev))
}

fn observations(states: usize, obs_dim: usize) -> Vec<f32> {
    (0..states * obs_dim)
        .map(|i| (i as f32 * 0.013).sin())
        .collect()
}

fn actor_critic(c: &mut Criterion) {
    let mut backends = vec![("flex", BackendChoice::Cpu)];
    if cfg!(feature = "wgpu") {
        backends.push(("wgpu", BackendChoice::Wgpu));
    }
    for (name, choice) in backends {
        let Some(mut p) = proposer(choice) else {
            eprintln!("actor_critic/{name}: backend not available, skipped");
            continue;
        };
        let mut g = c.benchmark_group(format!("actor_critic/{name}"));
        g.sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3));
        for states in STATES {
            let obs = observations(states, 20);
            let seeds: Vec<u64> = (0..states as u64).collect();
            let req = ProposeRequest {
                observations: &obs,
                batch: states,
                k: K,
                include_mean: true,
                seeds: &seeds,
            };
            p.propose(&req).expect("warm-up call"); // compiles the shapes on wgpu
            g.throughput(Throughput::Elements((states * K) as u64));
            g.bench_with_input(BenchmarkId::from_parameter(states), &req, |b, req| {
                b.iter(|| p.propose(req).expect("forward"))
            });
        }
        g.finish();
    }
}

fn dispatcher(c: &mut Criterion) {
    let obs = observations(1, 20);
    let req = ProposeRequest {
        observations: &obs,
        batch: 1,
        k: K,
        include_mean: true,
        seeds: &[7],
    };
    let mut g = c.benchmark_group("dispatcher");
    g.sample_size(30).measurement_time(Duration::from_secs(3));
    let mut direct = proposer(BackendChoice::Cpu).expect("flex is always there");
    g.bench_function("direct", |b| {
        b.iter(|| direct.propose(&req).expect("direct"))
    });
    let via = proposer(BackendChoice::Cpu).expect("flex is always there");
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || Ok(via)).expect("spawn");
    d.propose(&req).expect("warm-up");
    g.bench_function("dispatched", |b| {
        b.iter(|| d.propose(&req).expect("dispatched"))
    });
    g.finish();
}

criterion_group!(benches, actor_critic, dispatcher);
criterion_main!(benches);
