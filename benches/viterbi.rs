//! Viterbi and Kalman benchmarks.
//!
//! * `viterbi/T<frames>/<states>`: `viterbi::viterbi` over the paper's neighbour transition
//!   (`Transition::neighbour`: self plus every element sharing an edge or a node) on
//!   `mesh::ring_disk` meshes of 150, 1,014, 10,086 and 99,846 states, random log-emissions,
//!   T = 500 and 10,000 frames. T = 10,000 at 99,846 states (8 GB of log-emissions, about
//!   half a minute per call) is skipped. The throughput criterion prints is
//!   (transition nonzeros x frames) per second; ns per (nonzero x frame) = 1e9 / throughput
//!   (also printed on stderr with each problem's nnz).
//! * `viterbi_batch/<sequences>x500/<states>`: `viterbi_lanes::viterbi_batch` (8 sequences
//!   in lockstep) over 100 sequences of 500 frames, the paper experiment's shape per SNR,
//!   at 150 and 1,014 states; throughput as above, summed over the sequences.
//! * `kalman/new` and `kalman/filter_batch`: `KalmanFilter::new` (gain sequence up to its
//!   steady state) and `filter_batch` over 500 sequences x 500 frames with the argmax of
//!   every filtered state, on ring_disk(5, 16) (150 states, 192 measurements), J from
//!   `ForwardModel::jacobian` and A from `kalman::neighbour_state_matrix`.
//!
//! Run: `cargo bench --bench viterbi`.

use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use eittrack_rs::hmm::transition::{neighbour_stationary, Transition};
use eittrack_rs::hmm::viterbi::viterbi;
use eittrack_rs::hmm::viterbi_lanes::viterbi_batch;
use eittrack_rs::kalman::{neighbour_state_matrix, KalmanFilter};
use eittrack_rs::mesh::ring_disk;
use eittrack_rs::{ForwardModel, Protocol};
use faer::MatRef;
use std::hint::black_box;
use std::time::Duration;

/// n_rings for 150, 1,014, 10,086 and 99,846 states.
const RINGS: [usize; 4] = [5, 13, 41, 129];
const FRAMES: [usize; 2] = [500, 10_000];

/// xorshift64*: enough randomness for benchmark inputs, no dependency.
struct XorShift(u64);

impl XorShift {
    fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller; one of the pair).
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// Random log-emissions: log of uniform (0, 1] draws, (T x M) row-major.
fn log_emissions(rng: &mut XorShift, t: usize, m: usize) -> Vec<f64> {
    (0..t * m).map(|_| rng.uniform().ln()).collect()
}

fn bench_viterbi(c: &mut Criterion) {
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
    let mut group = c.benchmark_group("viterbi");
    for &t_len in &FRAMES {
        for n_rings in RINGS {
            let mesh = ring_disk(n_rings, 16).expect("ring_disk");
            let m = mesh.n_elements();
            if t_len * m > 200_000_000 {
                continue; // T = 10,000 at 99,846 states: skipped, see the module doc
            }
            let trans = Transition::neighbour(&mesh);
            let log_prior: Vec<f64> = neighbour_stationary(&mesh).iter().map(|p| p.ln()).collect();
            let le = log_emissions(&mut rng, t_len, m);
            let work = (trans.nnz() * t_len) as u64;
            eprintln!(
                "viterbi: M = {m}, nnz = {}, T = {t_len}, nnz x T = {work}",
                trans.nnz()
            );
            let per_call = work as f64 * 2e-9; // seconds at about 2 ns per (nonzero x frame)
            if per_call > 0.01 {
                group
                    .sample_size(10)
                    .sampling_mode(SamplingMode::Flat)
                    .warm_up_time(Duration::from_secs_f64(per_call.max(0.5)))
                    .measurement_time(Duration::from_secs_f64((12.0 * per_call).max(2.0)));
            } else {
                group
                    .sample_size(20)
                    .sampling_mode(SamplingMode::Auto)
                    .warm_up_time(Duration::from_millis(500))
                    .measurement_time(Duration::from_secs(2));
            }
            group.throughput(Throughput::Elements(work));
            group.bench_with_input(BenchmarkId::new(format!("T{t_len}"), m), &le, |b, le| {
                b.iter(|| viterbi(black_box(le), &trans, &log_prior).expect("viterbi"));
            });
        }
    }
    group.finish();

    const SEQUENCES: usize = 100;
    let mut group = c.benchmark_group("viterbi_batch");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(4));
    for n_rings in &RINGS[..2] {
        let mesh = ring_disk(*n_rings, 16).expect("ring_disk");
        let m = mesh.n_elements();
        let t_len = FRAMES[0];
        let trans = Transition::neighbour(&mesh);
        let log_prior: Vec<f64> = neighbour_stationary(&mesh).iter().map(|p| p.ln()).collect();
        let le = log_emissions(&mut rng, SEQUENCES * t_len, m);
        let (mut paths, mut scores) = (vec![0; SEQUENCES * t_len], vec![0.0; SEQUENCES]);
        group.throughput(Throughput::Elements(
            (trans.nnz() * t_len * SEQUENCES) as u64,
        ));
        group.bench_with_input(
            BenchmarkId::new(format!("{SEQUENCES}x{t_len}"), m),
            &le,
            |b, le| {
                b.iter(|| {
                    viterbi_batch(
                        black_box(le),
                        SEQUENCES,
                        &trans,
                        &log_prior,
                        &mut paths,
                        &mut scores,
                    )
                    .expect("viterbi_batch")
                });
            },
        );
    }
    group.finish();
}

fn bench_kalman(c: &mut Criterion) {
    const SEQUENCES: usize = 500;
    const T_LEN: usize = 500;
    let mesh = ring_disk(5, 16).expect("ring_disk");
    let n = mesh.n_elements();
    let fwd = ForwardModel::new(
        mesh.clone(),
        Protocol::opposite_adjacent(16).expect("protocol"),
        None,
    )
    .expect("ForwardModel::new");
    let n_meas = fwd.n_meas();
    let jac = fwd.jacobian(&vec![1.0; n]).expect("jacobian");
    let j = MatRef::from_row_major_slice(&jac, n_meas, n);
    let a = neighbour_state_matrix(&Transition::neighbour(&mesh));
    let mut rng = XorShift(0xD1B5_4A32_D192_ED03);
    // Difference frames of the size a 1000 S/m single-element target gives (1e-3..1e-1).
    let y: Vec<f64> = (0..SEQUENCES * T_LEN * n_meas)
        .map(|_| 1e-2 * rng.normal())
        .collect();

    let mut group = c.benchmark_group("kalman");
    group
        .sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    group.bench_function(BenchmarkId::new("new", format!("{n}x{n_meas}")), |b| {
        b.iter(|| KalmanFilter::new(a.as_ref(), j, 1.0, 1.0, 100_000).expect("KalmanFilter::new"));
    });
    let kf = KalmanFilter::new(a.as_ref(), j, 1.0, 1.0, 100_000).expect("KalmanFilter::new");
    eprintln!(
        "kalman: {n} states, {n_meas} measurements, {} gains until steady state",
        kf.n_gains()
    );
    let mut arg = vec![0usize; SEQUENCES * T_LEN];
    group.measurement_time(Duration::from_secs(16)); // about 1.5 s per call
    group.bench_function(
        BenchmarkId::new("filter_batch", format!("{SEQUENCES}x{T_LEN}")),
        |b| {
            b.iter(|| {
                kf.filter_batch(black_box(&y), SEQUENCES, T_LEN, &mut arg, |t, x, share| {
                    let (mut best, mut k) = (f64::NEG_INFINITY, 0);
                    for (i, &v) in x.iter().enumerate() {
                        if v > best {
                            best = v;
                            k = i;
                        }
                    }
                    share[t] = k;
                })
                .expect("filter_batch");
            });
        },
    );
    group.finish();
    black_box(&arg);
}

criterion_group!(benches, bench_viterbi, bench_kalman);
criterion_main!(benches);
