//! Bindings for simulated frames: the frames themselves, and the paper's trackers run on
//! them frame by frame without storing them.

use super::filters::PyKalmanFilter;
use super::sequences::PyTransition;
use super::*;
use crate::sim::frames::FrameSource;
use crate::sim::fused::{track_simulated as track, PaperHmm, Trackers};
use pyo3::types::PyDict;

/// The arguments both functions share: the dictionary (E, n), v0 (n), R x T element
/// indices (negative ones refused) and R seeds.
struct Simulation<'a> {
    dictionary: Cow<'a, [f64]>,
    v0: Cow<'a, [f64]>,
    n: usize,
    shape: (usize, usize),
    paths: Vec<usize>,
    seeds: Vec<u64>,
}

impl<'a> Simulation<'a> {
    fn new(
        dictionary: &'a PyReadonlyArray2<'_, f64>,
        v0: &'a PyReadonlyArray1<'_, f64>,
        paths: &PyReadonlyArray2<'_, i64>,
        seeds: &PyReadonlyArray1<'_, u64>,
    ) -> PyResult<Self> {
        let paths_usize = index_vec(paths, "paths")?;
        Ok(Simulation {
            dictionary: slice2(dictionary, "dictionary")?,
            v0: slice1(v0, "v0")?,
            n: dictionary.as_array().ncols(),
            shape: paths.as_array().dim(),
            paths: paths_usize,
            seeds: c_slice(seeds, "seeds")?.into_owned(),
        })
    }
}

/// Simulated frames (R, T, n) for trajectories `paths` (R, T) at `snr_db`; see
/// `simulate::noisy_frames`.
#[pyfunction]
pub fn noisy_frames<'py>(
    py: Python<'py>,
    dictionary: PyReadonlyArray2<'py, f64>,
    v0: PyReadonlyArray1<'py, f64>,
    paths: PyReadonlyArray2<'py, i64>,
    snr_db: f64,
    seeds: PyReadonlyArray1<'py, u64>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let sim = Simulation::new(&dictionary, &v0, &paths, &seeds)?;
    let ((r, t), n) = (sim.shape, sim.n);
    let out = py.detach(|| {
        crate::sim::frames::noisy_frames(
            &sim.dictionary,
            n,
            &sim.v0,
            &sim.paths,
            t,
            snr_db,
            &sim.seeds,
        )
    })?;
    Ok(Array3::from_shape_vec((r, t, n), out)
        .map_err(|e| shape_err("output", e.to_string()))?
        .into_pyarray(py))
}

/// The paper's trackers on the frames `noisy_frames` would give, frame by frame: a dict
/// with the (R, T) int64 state estimates of each tracker asked for ("jac": argmax of
/// `h_jac` y; "kf": argmax of the Kalman filter's states; "hmm": the Viterbi path of the
/// paper's emission from `h_hmm` y, with `transition` and prior `log_pi`), and "seconds",
/// the thread-seconds spent on noise and on each tracker.
#[pyfunction]
#[pyo3(signature = (dictionary, v0, paths, snr_db, seeds, *, h_jac=None, kalman=None, h_hmm=None, transition=None, log_pi=None, floor=1e-12, sign=1.0))]
#[allow(clippy::too_many_arguments)]
pub fn track_simulated<'py>(
    py: Python<'py>,
    dictionary: PyReadonlyArray2<'py, f64>,
    v0: PyReadonlyArray1<'py, f64>,
    paths: PyReadonlyArray2<'py, i64>,
    snr_db: f64,
    seeds: PyReadonlyArray1<'py, u64>,
    h_jac: Option<PyReadonlyArray2<'py, f64>>,
    kalman: Option<PyRef<'py, PyKalmanFilter>>,
    h_hmm: Option<PyReadonlyArray2<'py, f64>>,
    transition: Option<PyRef<'py, PyTransition>>,
    log_pi: Option<PyReadonlyArray1<'py, f64>>,
    floor: f64,
    sign: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let sim = Simulation::new(&dictionary, &v0, &paths, &seeds)?;
    let ((r, t), n) = (sim.shape, sim.n);
    for (arg, h) in [("h_jac", &h_jac), ("h_hmm", &h_hmm)] {
        if let Some(h) = h {
            if h.as_array().ncols() != n {
                return Err(shape_err(
                    arg,
                    format!("expected {n} columns (one per measurement)"),
                ));
            }
        }
    }
    let hj = h_jac.as_ref().map(|a| slice2(a, "h_jac")).transpose()?;
    let hh = h_hmm.as_ref().map(|a| slice2(a, "h_hmm")).transpose()?;
    let lp = log_pi.as_ref().map(|a| slice1(a, "log_pi")).transpose()?;
    let hmm = match (&hh, &transition, &lp) {
        (Some(h), Some(tr), Some(lp)) => Some(PaperHmm {
            h,
            transition: &tr.inner,
            log_pi: lp,
            floor,
        }),
        (None, None, None) => None,
        _ => {
            return Err(shape_err(
                "h_hmm",
                "the HMM needs h_hmm, transition and log_pi together".into(),
            ))
        }
    };
    let trackers = Trackers {
        jac: hj.as_deref(),
        kf: kalman.as_ref().map(|k| &k.inner),
        hmm,
        sign,
    };
    let est = py.detach(|| {
        let source = FrameSource::new(&sim.dictionary, n, &sim.v0, snr_db)?;
        track(&source, &sim.paths, t, &sim.seeds, &trackers)
    })?;
    let out = PyDict::new(py);
    for (name, states) in [("jac", est.jac), ("kf", est.kf), ("hmm", est.hmm)] {
        if let Some(s) = states {
            let s = s.into_iter().map(|k| k as i64).collect();
            out.set_item(name, to_array2(py, s, r, t)?)?;
        }
    }
    let secs = PyDict::new(py);
    secs.set_item("noise", est.seconds.noise)?;
    secs.set_item("jac", est.seconds.jac)?;
    secs.set_item("kf", est.seconds.kf)?;
    secs.set_item("hmm", est.seconds.hmm)?;
    out.set_item("seconds", secs)?;
    Ok(out)
}
