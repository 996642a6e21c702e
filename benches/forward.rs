//! Forward-model benchmarks on structured unit-disk meshes (`mesh::ring_disk`, 6 n^2
//! triangles) with the paper's protocol (`Protocol::opposite_adjacent(16)`, 192 rows).
//!
//! * `forward/new`: `ForwardModel::new`, the conductivity-independent part (element
//!   gradients, the sparsity pattern, the symbolic Cholesky factorisation).
//! * `forward/solve`: `ForwardModel::solve`, everything that depends on sigma: numeric
//!   assembly, numeric Cholesky factorisation, the unit-current solves (one per electrode,
//!   from which all 16 drive patterns follow) and the 192 voltages.
//! * `forward/jacobian`: `ForwardModel::jacobian` (includes its own factorisation).
//! * `forward/dictionary`: `ForwardModel::dictionary` at about 300 elements (one voltage
//!   vector per single-element target, by rank-2 updates).
//!
//! Run: `cargo bench --bench forward` (a few minutes; large meshes use 10 samples).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode};
use eittrack_rs::mesh::ring_disk;
use eittrack_rs::{ForwardModel, Protocol};
use std::hint::black_box;
use std::time::Duration;

/// n_rings of the meshes: 294, 2,904, 30,246 and 99,846 triangles.
const RINGS: [usize; 4] = [7, 22, 71, 129];

fn model(n_rings: usize) -> ForwardModel {
    let mesh = ring_disk(n_rings, 16).expect("ring_disk");
    ForwardModel::new(
        mesh,
        Protocol::opposite_adjacent(16).expect("protocol"),
        None,
    )
    .expect("ForwardModel::new")
}

/// A smooth, non-constant conductivity, so that no solver can special-case sigma = 1.
fn sigma(model: &ForwardModel) -> Vec<f64> {
    model
        .mesh()
        .centroids()
        .iter()
        .map(|c| 1.0 + 0.5 * (3.0 * c[0]).sin() * (2.0 * c[1]).cos())
        .collect()
}

/// Fewer samples and shorter windows as the mesh grows, so the whole run stays short.
fn configure(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    n_elem: usize,
) {
    if n_elem >= 20_000 {
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3))
            .sampling_mode(SamplingMode::Flat);
    } else {
        group
            .sample_size(30)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
    }
}

fn bench_forward(c: &mut Criterion) {
    for n_rings in RINGS {
        let fwd = model(n_rings);
        let n_elem = fwd.mesh().n_elements();
        let s = sigma(&fwd);
        let mut group = c.benchmark_group("forward");
        configure(&mut group, n_elem);
        group.bench_with_input(BenchmarkId::new("new", n_elem), &n_rings, |b, &n| {
            let mesh = ring_disk(n, 16).expect("ring_disk");
            let protocol = Protocol::opposite_adjacent(16).expect("protocol");
            b.iter_batched(
                || (mesh.clone(), protocol.clone()),
                |(m, p)| ForwardModel::new(m, p, None).expect("new"),
                criterion::BatchSize::LargeInput,
            );
        });
        group.bench_with_input(BenchmarkId::new("solve", n_elem), &s, |b, s| {
            b.iter(|| fwd.solve(black_box(s)).expect("solve"));
        });
        group.bench_with_input(BenchmarkId::new("jacobian", n_elem), &s, |b, s| {
            b.iter(|| fwd.jacobian(black_box(s)).expect("jacobian"));
        });
        if n_elem < 1_000 {
            let background = vec![1.0; n_elem];
            group.bench_with_input(
                BenchmarkId::new("dictionary", n_elem),
                &background,
                |b, bg| {
                    b.iter(|| fwd.dictionary(black_box(bg), 1000.0).expect("dictionary"));
                },
            );
        }
        group.finish();
    }
}

criterion_group!(benches, bench_forward);
criterion_main!(benches);
