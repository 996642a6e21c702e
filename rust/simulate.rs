//! Noisy difference voltages for simulated trajectories, drawn in parallel.

use crate::error::{ensure_finite, Error, Result};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;

/// Frames (R x T x n, row-major) y = v + s_t z - v0 for R trajectories `paths` (R x T
/// element indices into the rows of `dictionary`, E x n). The noise is Gaussian on the
/// absolute voltages v = dictionary[path], with std s_t = rms(v_t) / 10^(snr/20), drawn
/// for trajectory r from a Xoshiro256++ stream seeded with `seeds[r]`: the result depends
/// only on the seeds, not on the number of threads.
pub fn noisy_frames(
    dictionary: &[f64],
    n: usize,
    v0: &[f64],
    paths: &[usize],
    t_len: usize,
    snr_db: f64,
    seeds: &[u64],
) -> Result<Vec<f64>> {
    if n == 0 || dictionary.len() % n != 0 || v0.len() != n {
        return Err(Error::arg(
            "dictionary",
            "rows and v0 must have the same length",
        ));
    }
    let e = dictionary.len() / n;
    if t_len == 0 || paths.len() != seeds.len() * t_len {
        return Err(Error::arg(
            "paths",
            "expected one row of T indices per seed",
        ));
    }
    if let Some(&k) = paths.iter().find(|&&k| k >= e) {
        return Err(Error::arg(
            "paths",
            format!("element {k} out of range for {e} rows"),
        ));
    }
    ensure_finite("snr", &[snr_db])?;
    let scale = 10f64.powf(-snr_db / 20.0);
    let mut out = vec![0.0; paths.len() * n];
    out.par_chunks_mut(t_len * n)
        .zip(paths.par_chunks(t_len))
        .zip(seeds.par_iter())
        .for_each(|((o, path), &seed)| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            for (row, &k) in o.chunks_mut(n).zip(path) {
                let v = &dictionary[k * n..(k + 1) * n];
                let rms = (v.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
                let s = rms * scale;
                for ((y, &vi), &v0i) in row.iter_mut().zip(v).zip(v0) {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    *y = vi - v0i + s * z;
                }
            }
        });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_requested_snr_and_is_repeatable() {
        let n = 64;
        let dict: Vec<f64> = (0..2 * n).map(|i| 1.0 + (i % 7) as f64).collect();
        let v0 = vec![0.5; n];
        let paths = [0, 1, 1, 0, 1, 0, 0, 1].repeat(500);
        let a = noisy_frames(&dict, n, &v0, &paths, 4000, 20.0, &[7]).unwrap();
        let b = noisy_frames(&dict, n, &v0, &paths, 4000, 20.0, &[7]).unwrap();
        assert_eq!(a, b);
        // Measured SNR of the simulated noise: 20 log10(rms(v) / rms(noise)).
        let (mut sig, mut noise) = (0.0, 0.0);
        for (t, &k) in paths.iter().enumerate() {
            for i in 0..n {
                let v = dict[k * n + i];
                sig += v * v;
                noise += (a[t * n + i] - (v - v0[i])).powi(2);
            }
        }
        let snr = 10.0 * (sig / noise).log10();
        assert!((snr - 20.0).abs() < 0.05, "{snr}");
    }
}
