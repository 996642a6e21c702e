//! The scaled recursions against the log-space ones.

use super::*;
use crate::hmm::gaussian::GaussianKernel;
use crate::mesh::ring_disk;

/// Sharp emissions around a moving point, and a jump that revives a far region: the
/// scaled recursions against the log-space ones (the implementation they replace).
fn case(sharp: f64, jump: bool) -> (Transition, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mesh = ring_disk(6, 16).unwrap();
    let c = mesh.centroids();
    let k = GaussianKernel::new(&mesh, 0.5).unwrap();
    let trans = k.transition(0.12, 3.0).unwrap();
    let m = c.len();
    let lp: Vec<f64> = trans.stationary().unwrap().iter().map(|p| p.ln()).collect();
    let le = moving_point_emissions(&c, sharp, jump);
    let pos: Vec<f64> = c.iter().flat_map(|p| [p[0], p[1]]).collect();
    assert_eq!(pos.len(), 2 * m);
    (trans, le, lp, pos)
}

#[test]
fn scaled_equals_log_space() {
    for (sharp, jump) in [(5.0, false), (300.0, false), (300.0, true)] {
        let (trans, le, lp, pos) = case(sharp, jump);
        let m = trans.n_states();
        let (reference, ll) = logspace::marginals(&le, &trans, &lp, true).unwrap();
        let p = posterior(&le, &trans, &lp, &pos, true).unwrap();
        assert_same_posterior(&p, &reference, ll, &pos, m);
        let f = filtered(&le, &trans, &lp).unwrap();
        let g = logspace::marginals(&le, &trans, &lp, false).unwrap();
        assert!((f.1 - g.1).abs() < 1e-8 * g.1.abs().max(1.0));
        for (a, b) in f.0.iter().zip(&g.0) {
            assert!((a - b).abs() < 1e-10);
        }
        assert!((log_likelihood(&le, &trans, &lp).unwrap() - ll).abs() < 1e-8 * ll.abs());
    }
}

/// A state far below the others carries the next frame's whole emission: the pruned
/// product would lose it, so the step is redone in full; where the same state does not
/// matter, the pruned product is kept.
#[test]
fn pruned_prediction_is_redone_when_what_it_left_out_matters() {
    let mesh = ring_disk(6, 16).unwrap();
    let trans = GaussianKernel::new(&mesh, 0.2)
        .unwrap()
        .transition(0.03, 3.0)
        .unwrap();
    let m = trans.n_states();
    let moved = |j: usize| {
        let (mut p, mut out) = (vec![0.0; m], vec![0.0; m]);
        p[j] = 1.0;
        trans.propagate(&p, &mut out);
        out
    };
    let (near, far) = (moved(0), moved(m - 1));
    // The emission lives where only the far state can go.
    let e: Vec<f64> = near
        .iter()
        .zip(&far)
        .map(|(&a, &b)| f64::from(u8::from(a == 0.0 && b > 0.0)))
        .collect();
    assert!(e.iter().sum::<f64>() > 0.0);
    let (mut alpha, mut full, mut pred) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    alpha[0] = 1.0;
    alpha[m - 1] = 1e-19; // below FAST's floor
    trans.propagate(&alpha, &mut full);
    predict(FAST, &trans, &alpha, &e, &mut pred);
    assert_eq!(pred, full, "the far state's mass must be kept");
    let ones = vec![1.0; m];
    predict(FAST, &trans, &alpha, &ones, &mut pred);
    assert!(pred != full, "a harmless omission keeps the pruned product");
    let gap: f64 = full.iter().zip(&pred).map(|(a, b)| a - b).sum();
    assert!((0.0..=1e-18).contains(&gap));
}

/// A far jump at a sharpness no double can carry in linear space: the sequence goes to
/// log space and gives exactly its answer.
#[test]
fn hopeless_underflow_falls_back_to_log_space() {
    let (trans, le, lp, pos) = case(1e5, true);
    let (reference, ll) = logspace::marginals(&le, &trans, &lp, true).unwrap();
    let p = posterior(&le, &trans, &lp, &pos, true).unwrap();
    assert_eq!(p.log_likelihood, ll);
    assert_eq!(p.marginals.unwrap(), reference);
}
