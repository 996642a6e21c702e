//! Noisy difference voltages for simulated trajectories, drawn in parallel.

use crate::error::{checked_count, ensure_finite, try_filled, Error, Result};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;

/// Noisy difference frames y = v + s z - v0 of single-element targets: v = the
/// dictionary row of the target's element, z standard Gaussian, s = rms(v) / 10^(snr/20)
/// (noise on the absolute voltages, at the requested SNR frame by frame).
pub struct FrameSource<'a> {
    dictionary: &'a [f64],
    v0: &'a [f64],
    /// rms(v) / 10^(snr/20) per dictionary row: the noise std of a target in that element.
    noise_std: Vec<f64>,
}

impl<'a> FrameSource<'a> {
    /// `dictionary` (E x n, row-major) and `v0` (n).
    pub fn new(dictionary: &'a [f64], n: usize, v0: &'a [f64], snr_db: f64) -> Result<Self> {
        if n == 0 || dictionary.len() % n != 0 || v0.len() != n {
            return Err(Error::arg(
                "dictionary",
                "rows and v0 must have the same length",
            ));
        }
        ensure_finite("snr_db", &[snr_db])?;
        // Noise of a non-finite row or offset would be NaN in every frame drawn from it.
        ensure_finite("dictionary", dictionary)?;
        ensure_finite("v0", v0)?;
        let scale = 10f64.powf(-snr_db / 20.0);
        let noise_std = dictionary
            .chunks(n)
            .map(|v| (v.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt() * scale)
            .collect();
        Ok(FrameSource {
            dictionary,
            v0,
            noise_std,
        })
    }

    pub fn n_meas(&self) -> usize {
        self.v0.len()
    }

    /// Checks that R x T `paths` index the dictionary's rows, one row of T per seed.
    pub fn check_paths(&self, paths: &[usize], t_len: usize, seeds: &[u64]) -> Result<()> {
        let e = self.dictionary.len() / self.n_meas();
        if t_len == 0 || paths.len() != seeds.len() * t_len {
            return Err(Error::arg(
                "paths",
                "expected one row of T indices per seed",
            ));
        }
        match paths.iter().find(|&&k| k >= e) {
            Some(&k) => Err(Error::arg(
                "paths",
                format!("element {k} out of range for {e} rows"),
            )),
            None => Ok(()),
        }
    }

    /// The random stream of the trajectory with this seed: its frames depend on the seed
    /// alone, not on threads or on how the frames are consumed.
    pub fn stream(seed: u64) -> Xoshiro256PlusPlus {
        Xoshiro256PlusPlus::seed_from_u64(seed)
    }

    /// The next frame of a target in element `k` into `out` (n values).
    pub fn frame(&self, k: usize, rng: &mut Xoshiro256PlusPlus, out: &mut [f64]) {
        let n = self.n_meas();
        let v = &self.dictionary[k * n..(k + 1) * n];
        let s = self.noise_std[k];
        for ((y, &vi), &v0i) in out.iter_mut().zip(v).zip(self.v0) {
            let z: f64 = StandardNormal.sample(rng);
            *y = vi - v0i + s * z;
        }
    }
}

/// Frames (R x T x n, row-major) for R trajectories `paths` (R x T element indices into the
/// rows of `dictionary`, E x n), trajectory r drawn from the stream of `seeds[r]`.
pub fn noisy_frames(
    dictionary: &[f64],
    n: usize,
    v0: &[f64],
    paths: &[usize],
    t_len: usize,
    snr_db: f64,
    seeds: &[u64],
) -> Result<Vec<f64>> {
    let source = FrameSource::new(dictionary, n, v0, snr_db)?;
    source.check_paths(paths, t_len, seeds)?;
    // A few short paths over long rows can ask for far more than the inputs hold.
    let mut out = try_filled("paths", checked_count("paths", &[paths.len(), n])?, 0.0)?;
    // One trajectory per task; its frames depend on its seed alone, not on the threads.
    crate::threads::run(|_| {
        out.par_chunks_mut(t_len * n)
            .zip(paths.par_chunks(t_len))
            .zip(seeds.par_iter())
            .for_each(|((o, path), &seed)| {
                let mut rng = FrameSource::stream(seed);
                for (row, &k) in o.chunks_mut(n).zip(path) {
                    source.frame(k, &mut rng, row);
                }
            });
        Ok(())
    })?;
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
