//! Batched localization (Eqs. (7)–(10)) at the target sizes: 10 k queries against 10 k nodes and
//! one query against 100 k nodes, m = 1024, top-5, on rayon's default pool (all cores).
//!
//! Run: `cargo bench -p topomap-mapper --bench localize`; the `time` line is CPU time per call
//! summed over rayon's threads (see `common/mod.rs`): on 2 free cores the wall time is about half.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};

mod common;
use common::CpuTime;
use topomap_mapper::{Localizer, Map, MapParts, Params};

const M: usize = 1024;

/// Deterministic pseudo-random numbers in [0, 1) (xorshift64*).
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// A map of `nodes` nodes with features like GoogLeNet's pooled ones (non-negative, mostly < 2).
fn map(nodes: usize, rng: &mut Rng) -> Map {
    Map::from_parts(MapParts {
        params: Params::default(),
        position_dims: 2,
        feature_dims: M,
        positions: (0..nodes).flat_map(|j| [j as f64, 0.0]).collect(),
        c: (0..nodes * M)
            .map(|_| 2.0 * rng.unit() * rng.unit())
            .collect(),
        delta: (0..nodes * M).map(|_| 0.5 * rng.unit()).collect(),
        last: vec![None; nodes],
        edges: vec![],
        last_visited: None,
        steps: nodes as u64,
    })
    .expect("valid map")
}

fn bench_localize(c: &mut Criterion<CpuTime>) {
    let mut rng = Rng(0x0123_4567_89AB_CDEF);
    let mut group = c.benchmark_group("localize/m=1024");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(10));

    let big = map(100_000, &mut rng);
    let localizer = Localizer::new(&big, 1.0).expect("valid slope");
    drop(big);
    let query: Vec<f32> = (0..M).map(|_| 2.0 * rng.unit() * rng.unit()).collect();
    group.bench_function("1 query x 100k nodes", |b| {
        b.iter(|| black_box(localizer.top_k(&query, 5).expect("valid query")))
    });
    drop(localizer);

    let nodes = map(10_000, &mut rng);
    let localizer = Localizer::new(&nodes, 1.0).expect("valid slope");
    let queries: Vec<f32> = (0..10_000 * M)
        .map(|_| 2.0 * rng.unit() * rng.unit())
        .collect();
    group.bench_function("10k queries x 10k nodes", |b| {
        b.iter(|| black_box(localizer.top_k(&queries, 5).expect("valid queries")))
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(CpuTime);
    targets = bench_localize
}
criterion_main!(benches);
