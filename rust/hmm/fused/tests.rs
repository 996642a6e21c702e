//! The fused pass against separate ones.

use super::*;
use crate::hmm::gaussian::GaussianKernel;
use crate::hmm::scaled::moving_point_emissions as emissions;
use crate::mesh::ring_disk;

/// Each walk's fused log-likelihood against `scaled::log_likelihood` alone (the
/// separate probes), to 1e-12 relative: the sums run in another order, and each of
/// the 60 steps may differ by rounding (1e-16) or by what a pruned product left out
/// (under PRUNE_TOL = 1e-13 of the step). Returns the first fused pass's own results.
fn assert_as_separate(
    k: &GaussianKernel,
    le: &[f64],
    steps: &[f64],
    shape: f64,
) -> Vec<Option<f64>> {
    let got = k.log_likelihoods(le, steps, shape, 3.0, None).unwrap();
    let walks: Vec<Transition> = steps
        .iter()
        .map(|&s| k.ring(s, shape, 3.0).unwrap())
        .collect();
    let lps: Vec<Vec<f64>> = walks
        .iter()
        .map(|t| t.stationary().unwrap().iter().map(|p| p.ln()).collect())
        .collect();
    for ((t, lp), g) in walks.iter().zip(&lps).zip(&got) {
        let want = scaled::log_likelihood(le, t, lp).unwrap();
        assert!((g - want).abs() <= 1e-12 * want.abs(), "{g} vs {want}");
    }
    // The first fused group's own results.
    let walks = &walks[..walks.len().min(LANES)];
    let refs: Vec<&Transition> = walks.iter().collect();
    let pis: Vec<&[f64]> = walks.iter().map(|t| t.closed_form().unwrap()).collect();
    let pr: Vec<&[f64]> = lps[..walks.len()].iter().map(Vec::as_slice).collect();
    fused_forward(le, &refs, &pis, &pr)
}

/// Broad emissions (every state active: the active-state recursion refuses them, so
/// the fused pass runs) under Gaussian and annular walks, three and five at once (two
/// groups).
/// The kernel of the two comparisons' mesh (a 6-ring disk, reach 0.6) and
/// `moving_point_emissions` on it (`scale`, `jump` as there).
fn kernel_and_emissions(scale: f64, jump: bool) -> (GaussianKernel, Vec<f64>) {
    let mesh = ring_disk(6, 16).unwrap();
    let le = emissions(&mesh.centroids(), scale, jump);
    (GaussianKernel::new(&mesh, 0.6).unwrap(), le)
}

#[test]
fn fused_pass_equals_separate_passes() {
    let (k, le) = kernel_and_emissions(5.0, false);
    for shape in [0.0, 1.5] {
        let fused = assert_as_separate(&k, &le, &[0.2, 0.15, 0.1], shape);
        assert!(fused.iter().all(Option::is_some), "{fused:?}");
    }
    assert_as_separate(&k, &le, &[0.2, 0.17, 0.15, 0.12, 0.1], 0.0);
}

/// A jump that a short walk cannot follow in linear space: its lane leaves the fused
/// pass (the separate pass goes to log space), the longer walk's stays.
#[test]
fn a_walk_that_underflows_is_run_alone() {
    let (k, le) = kernel_and_emissions(300.0, true);
    let fused = assert_as_separate(&k, &le, &[0.2, 0.03], 0.0);
    assert!(fused[0].is_some() && fused[1].is_none(), "{fused:?}");
}

#[test]
fn bad_input_is_refused_by_name() {
    let mesh = ring_disk(4, 16).unwrap();
    let k = GaussianKernel::new(&mesh, 0.3).unwrap();
    let m = k.n_states();
    let le = emissions(&mesh.centroids(), 5.0, false);
    let arg = |r: Result<Vec<f64>>| match r.unwrap_err() {
        Error::InvalidArgument { arg, .. } => arg,
        e => panic!("{e}"),
    };
    assert_eq!(
        arg(k.log_likelihoods(&le, &[0.05, 0.2], 0.0, 3.0, None)),
        "step"
    );
    assert_eq!(
        arg(k.log_likelihoods(&le, &[f64::NAN], 0.0, 3.0, None)),
        "step"
    );
    assert_eq!(arg(k.log_likelihoods(&le, &[], 0.0, 3.0, None)), "steps");
    assert_eq!(
        arg(k.log_likelihoods(&le[1..], &[0.05], 0.0, 3.0, None)),
        "log_emission"
    );
    let mut nan = le.clone();
    nan[7] = f64::NAN;
    assert_eq!(
        arg(k.log_likelihoods(&nan, &[0.05], 0.0, 3.0, None)),
        "log_emission"
    );
    let short = vec![0.0; m - 1];
    assert_eq!(
        arg(k.log_likelihoods(&le, &[0.05], 0.0, 3.0, Some(&short))),
        "log_prior"
    );
}
