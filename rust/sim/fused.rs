//! The paper's three trackers (JAC, Kalman, HMM) over simulated sequences, fused frame by
//! frame. A group of sequences advances one frame at a time through the noise, H y, its
//! argmax, the Kalman update, the emission and the lockstep Viterbi recursion, on data
//! that stays in cache: no frame or reconstruction array is ever stored. On this kind of
//! machine one pass over a 60 MB array costs about as much as the products themselves.
//! Every step is the code the separate functions use (`FrameSource`, `kalman::Batch`,
//! `log_frame`, `Lockstep`), so the estimates are theirs.

use crate::error::{checked_count, ensure_finite, ensure_fits, Error, Result};
use crate::hmm::emission::{check_floor, check_sign, log_frame};
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{infeasible, with_back_pointer, BackPointer};
use crate::hmm::viterbi_lanes::{name_sequence, Lanes, Lockstep, LANES};
use crate::kalman::{Batch, KalmanFilter};
use crate::reconstruct::peak;
use crate::sim::frames::FrameSource;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;
use std::time::Instant;

/// The paper's HMM: emission from H y (H is M x n, row-major) normalised and divided by
/// the stationary distribution `exp(log_pi)`, which is also the prior.
pub struct PaperHmm<'a> {
    pub h: &'a [f64],
    pub transition: &'a Transition,
    pub log_pi: &'a [f64],
    pub floor: f64,
}

/// Which trackers to run. `jac` is H (M x n, row-major); `sign` = +1 for a conductive
/// target (argmax, (x)_+), -1 for an insulating one.
pub struct Trackers<'a> {
    pub jac: Option<&'a [f64]>,
    pub kf: Option<&'a KalmanFilter>,
    pub hmm: Option<PaperHmm<'a>>,
    pub sign: f64,
}

/// Thread-seconds spent in each part, summed over threads.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Seconds {
    pub noise: f64,
    pub jac: f64,
    pub kf: f64,
    pub hmm: f64,
}

impl std::ops::Add for Seconds {
    type Output = Seconds;
    fn add(self, o: Seconds) -> Seconds {
        Seconds {
            noise: self.noise + o.noise,
            jac: self.jac + o.jac,
            kf: self.kf + o.kf,
            hmm: self.hmm + o.hmm,
        }
    }
}

/// Estimated states (R x T, row-major) of each tracker that ran.
pub struct Estimates {
    pub jac: Option<Vec<usize>>,
    pub kf: Option<Vec<usize>>,
    pub hmm: Option<Vec<usize>>,
    pub seconds: Seconds,
}

/// Sequences per task, a multiple of the Viterbi lanes. Fixed, so that the tasks do not
/// depend on the number of threads, and small, so that a few hundred sequences make several
/// tasks per thread: the threads then share the work out evenly, also when another process
/// takes part of a core. The cost per sequence measured the same from 8 to 64 sequences per
/// group (1.35 to 1.46 CPU-seconds for the experiment's 5 x 100 sequences, one thread).
const GROUP: usize = 2 * LANES;

/// Runs `trackers` on the frames of R trajectories (`paths`, R x T, element indices of the
/// source's dictionary), trajectory r drawn from the stream of `seeds[r]`: the same frames
/// as `simulate::noisy_frames`.
pub fn track_simulated(
    source: &FrameSource,
    paths: &[usize],
    t_len: usize,
    seeds: &[u64],
    trackers: &Trackers,
) -> Result<Estimates> {
    source.check_paths(paths, t_len, seeds)?;
    let n = source.n_meas();
    check_sign(trackers.sign)?;
    if let Some(h) = trackers.jac {
        check_h("h_jac", h, n)?;
    }
    if let Some(kf) = trackers.kf {
        if kf.n_meas() != n {
            return Err(Error::arg(
                "kalman",
                format!("filter has {} measurements, frames {n}", kf.n_meas()),
            ));
        }
    }
    let max_in = match &trackers.hmm {
        Some(hmm) => {
            let m = hmm.transition.n_states();
            check_h("h_hmm", hmm.h, n)?;
            if hmm.h.len() != m * n || hmm.log_pi.len() != m {
                return Err(Error::arg(
                    "h_hmm",
                    format!("expected {m} rows and log_pi entries, one per state"),
                ));
            }
            ensure_finite("log_pi", hmm.log_pi)?;
            check_floor(hmm.floor)?;
            hmm.transition.max_in_degree()
        }
        None => 0,
    };
    if let Some(hmm) = &trackers.hmm {
        // The lockstep Viterbi keeps T x M back-pointers (4 bytes at most) per sequence in
        // flight: at most a group of GROUP per thread.
        let in_flight =
            (seeds.len().div_ceil(LANES) * LANES).min(crate::threads::num_threads().max(1) * GROUP);
        let back = checked_count("paths", &[t_len, hmm.transition.n_states(), in_flight])?;
        ensure_fits("paths", back, 4)?;
    }
    with_back_pointer!(max_in, run(source, paths, t_len, seeds, trackers))
}

fn check_h(arg: &str, h: &[f64], n: usize) -> Result<()> {
    if h.is_empty() || h.len() % n != 0 {
        return Err(Error::arg(
            arg,
            format!("expected rows of {n} values, got {} values", h.len()),
        ));
    }
    ensure_finite(arg, h)
}

fn run<B: BackPointer>(
    source: &FrameSource,
    paths: &[usize],
    t_len: usize,
    seeds: &[u64],
    trackers: &Trackers,
) -> Result<Estimates> {
    let r = seeds.len();
    let mut out = vec![[0usize; 3]; r * t_len];
    let seconds = crate::threads::run(|_| {
        let seconds = paths
            .par_chunks(GROUP * t_len)
            .zip(seeds.par_chunks(GROUP))
            .zip(out.par_chunks_mut(GROUP * t_len))
            .enumerate()
            .map(|(g, ((p, s), o))| {
                chunk::<B>(source, p, s, t_len, trackers, o)
                    .map_err(|seq| name_sequence(infeasible(), g * GROUP + seq))
            })
            .try_reduce(Seconds::default, |a, b| Ok(a + b))?;
        crate::simd::clear_upper_everywhere();
        Ok(seconds)
    })?;
    let column = |k: usize| out.iter().map(|e| e[k]).collect::<Vec<_>>();
    Ok(Estimates {
        jac: trackers.jac.map(|_| column(0)),
        kf: trackers.kf.map(|_| column(1)),
        hmm: trackers.hmm.as_ref().map(|_| column(2)),
        seconds,
    })
}

/// x = H y for the group's frames: H (rows x n, row-major), y column s at `y[s * stride..]`,
/// x column-major (rows x c).
fn product(h: &[f64], y: &[f64], n: usize, stride: usize, c: usize, x: &mut [f64]) {
    let rows = h.len() / n;
    matmul(
        MatMut::from_column_major_slice_mut(x, rows, c),
        Accum::Replace,
        MatRef::from_row_major_slice(h, rows, n),
        MatRef::from_column_major_slice_with_stride(y, n, c, stride),
        1.0,
        Par::Seq,
    );
    crate::simd::clear_upper();
}

/// One group of c sequences, frame by frame; `out[s * T + t]` gets (jac, kf, hmm) states.
/// `Err(s)` when sequence s of the group has no feasible HMM path.
fn chunk<B: BackPointer>(
    source: &FrameSource,
    paths: &[usize],
    seeds: &[u64],
    t_len: usize,
    tr: &Trackers,
    out: &mut [[usize; 3]],
) -> std::result::Result<Seconds, usize> {
    let (c, n) = (seeds.len(), source.n_meas());
    let mut secs = Seconds::default();
    let mut rngs: Vec<_> = seeds.iter().map(|&s| FrameSource::stream(s)).collect();
    // With the Kalman filter, frames go straight into its batch's [y; x] columns.
    let mut batch = tr.kf.map(|kf| Batch::new(kf, c));
    let stride = tr.kf.map_or(n, |kf| n + kf.n_states());
    let mut own_y = if batch.is_none() {
        vec![0.0; n * c]
    } else {
        Vec::new()
    };
    let h_jac = tr.jac;
    let h_hmm = tr.hmm.as_ref().map(|h| h.h);
    // JAC and HMM share one product when they use the same H.
    let shared = h_jac.is_some() && h_jac == h_hmm;
    let mut x_jac = h_jac.map_or(Vec::new(), |h| vec![0.0; h.len() / n * c]);
    let mut x_hmm = match h_hmm {
        Some(h) if !shared => vec![0.0; h.len() / n * c],
        _ => Vec::new(),
    };
    let m_hmm = tr.hmm.as_ref().map_or(0, |h| h.transition.n_states());
    let mut lock: Vec<Lockstep<B>> = match &tr.hmm {
        Some(h) => (0..c.div_ceil(LANES))
            .map(|_| Lockstep::new(h.transition, h.log_pi, t_len))
            .collect(),
        None => Vec::new(),
    };
    let mut em: Vec<Lanes> = vec![[0.0; LANES]; m_hmm];
    let mut le = vec![0.0; m_hmm];
    for t in 0..t_len {
        let clock = Instant::now();
        let y: &mut [f64] = match &mut batch {
            Some(b) => &mut b.z,
            None => &mut own_y,
        };
        for (s, rng) in rngs.iter_mut().enumerate() {
            source.frame(
                paths[s * t_len + t],
                rng,
                &mut y[s * stride..s * stride + n],
            );
        }
        let y: &[f64] = y;
        let clock = lap(clock, &mut secs.noise);
        if let Some(h) = h_jac {
            product(h, y, n, stride, c, &mut x_jac);
            let m = h.len() / n;
            for (s, x) in x_jac.chunks(m).enumerate() {
                out[s * t_len + t][0] = peak(x, tr.sign);
            }
        }
        let clock = lap(clock, &mut secs.jac);
        if let Some(hmm) = &tr.hmm {
            let x = if shared {
                &x_jac
            } else {
                product(hmm.h, y, n, stride, c, &mut x_hmm);
                &x_hmm
            };
            for (g, run) in lock.iter_mut().enumerate() {
                for l in 0..LANES {
                    let s = g * LANES + l;
                    if s < c {
                        let xs = &x[s * m_hmm..(s + 1) * m_hmm];
                        log_frame(xs, &mut le, hmm.log_pi, hmm.floor, tr.sign);
                    } else {
                        le.fill(0.0);
                    }
                    for (e, &v) in em.iter_mut().zip(&le) {
                        e[l] = v;
                    }
                }
                run.push(&em);
            }
        }
        let clock = lap(clock, &mut secs.hmm);
        if let (Some(kf), Some(b)) = (tr.kf, &mut batch) {
            b.update(kf, t);
            for (s, x) in b.x.chunks(kf.n_states()).enumerate() {
                out[s * t_len + t][1] = peak(x, tr.sign);
            }
        }
        lap(clock, &mut secs.kf);
    }
    let clock = Instant::now();
    let (mut path, mut score) = (vec![0; LANES * t_len], [0.0; LANES]);
    for (g, run) in lock.iter().enumerate() {
        let lanes = (c - g * LANES).min(LANES);
        run.finish(&mut path[..lanes * t_len], &mut score[..lanes])
            .map_err(|l| g * LANES + l)?;
        for (k, &state) in path[..lanes * t_len].iter().enumerate() {
            out[g * LANES * t_len + k][2] = state;
        }
    }
    lap(clock, &mut secs.hmm);
    Ok(secs)
}

/// Adds the time since `clock` to `total` and starts the next lap.
fn lap(clock: Instant, total: &mut f64) -> Instant {
    let now = Instant::now();
    *total += (now - clock).as_secs_f64();
    now
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::emission::paper_log_emission;
    use crate::hmm::transition::neighbour_stationary;
    use crate::hmm::viterbi::viterbi;
    use crate::kalman::neighbour_state_matrix;
    use crate::mesh::ring_disk;
    use crate::sim::frames::noisy_frames;
    use crate::testing::xorshift;

    fn values(len: usize, seed: u64, scale: f64) -> Vec<f64> {
        xorshift(seed, len)
            .into_iter()
            .map(|x| scale * ((x % 2001) as f64 / 1000.0 - 1.0))
            .collect()
    }

    /// Against the separate functions on stored frames: `noisy_frames`, H y with its
    /// argmax, `KalmanFilter::filter_batch`, `paper_log_emission` and the one-sequence
    /// Viterbi. 13 sequences: more than one task and a partial group of lanes.
    #[test]
    fn equals_the_separate_functions() {
        let mesh = ring_disk(3, 8).unwrap();
        let trans = Transition::neighbour(&mesh);
        let m = trans.n_states();
        let (n, e, r, t) = (24, 40, 13, 30);
        let dictionary: Vec<f64> = values(e * n, 1, 1.0).iter().map(|v| v + 2.0).collect();
        let v0 = vec![2.0; n];
        let paths: Vec<usize> = (0..r * t).map(|k| (k * 7 + k / t) % e).collect();
        let seeds: Vec<u64> = (0..r as u64).map(|s| s * 1000 + 3).collect();
        let h_jac = values(m * n, 2, 0.5);
        let h_hmm = values(m * n, 3, 0.5);
        let j = values(n * m, 4, 0.1);
        let a = neighbour_state_matrix(&trans);
        let kf = KalmanFilter::new(
            a.as_ref(),
            MatRef::from_row_major_slice(&j, n, m),
            1.0,
            1.0,
            t,
        )
        .unwrap();
        let log_pi: Vec<f64> = neighbour_stationary(&mesh).iter().map(|p| p.ln()).collect();
        let source = FrameSource::new(&dictionary, n, &v0, 30.0).unwrap();
        let est = track_simulated(
            &source,
            &paths,
            t,
            &seeds,
            &Trackers {
                jac: Some(&h_jac),
                kf: Some(&kf),
                hmm: Some(PaperHmm {
                    h: &h_hmm,
                    transition: &trans,
                    log_pi: &log_pi,
                    floor: 1e-9,
                }),
                sign: 1.0,
            },
        )
        .unwrap();

        let y = noisy_frames(&dictionary, n, &v0, &paths, t, 30.0, &seeds).unwrap();
        let product = |h: &[f64], frame: &[f64]| -> Vec<f64> {
            h.chunks(n)
                .map(|row| row.iter().zip(frame).map(|(a, b)| a * b).sum())
                .collect()
        };
        let jac: Vec<usize> = y
            .chunks(n)
            .map(|f| peak(&product(&h_jac, f), 1.0))
            .collect();
        assert_eq!(est.jac.unwrap(), jac);
        let mut kf_states = vec![0usize; r * t];
        kf.filter_batch(&y, r, t, &mut kf_states, |ti, x, share| {
            share[ti] = peak(x, 1.0)
        })
        .unwrap();
        assert_eq!(est.kf.unwrap(), kf_states);
        // The emissions from a plain dot product may differ from the GEMM's in the last
        // bits; the Viterbi paths of these continuous values must not.
        let x: Vec<f64> = y.chunks(n).flat_map(|f| product(&h_hmm, f)).collect();
        let mut le = vec![0.0; x.len()];
        paper_log_emission(&x, &mut le, m, &log_pi, 1e-9, 1.0).unwrap();
        let hmm = est.hmm.unwrap();
        for s in 0..r {
            let (path, _) = viterbi(&le[s * t * m..(s + 1) * t * m], &trans, &log_pi).unwrap();
            assert_eq!(&hmm[s * t..(s + 1) * t], &path[..], "sequence {s}");
        }
    }

    #[test]
    fn refuses_a_sign_other_than_plus_or_minus_one() {
        let (d, v0) = (vec![1.0; 4], vec![1.0; 2]);
        let source = FrameSource::new(&d, 2, &v0, 20.0).unwrap();
        let h = [1.0, 0.0];
        let tr = Trackers {
            jac: Some(&h),
            kf: None,
            hmm: None,
            sign: 0.0,
        };
        let err = track_simulated(&source, &[0, 1], 2, &[1], &tr)
            .err()
            .unwrap();
        assert!(matches!(err, Error::InvalidArgument { ref arg, .. } if arg == "sign"));
    }
}
