//! Core checks of the forward model against closed forms and brute force. The pyEIT and
//! analytic-disk comparisons live in the Python tests.

use super::ForwardModel;
use crate::mesh::{ring_disk, Mesh};
use crate::protocol::Protocol;

fn rectangle(nx: usize, ny: usize, lx: f64, w: f64) -> Mesh {
    let mut nodes = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            nodes.push([lx * i as f64 / nx as f64, w * j as f64 / ny as f64]);
        }
    }
    let id = |i: usize, j: usize| j * (nx + 1) + i;
    let mut elements = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            elements.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            elements.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    let left = (0..=ny).map(|j| id(0, j)).collect();
    let right = (0..=ny).map(|j| id(nx, j)).collect();
    Mesh::new(nodes, elements, vec![left, right]).unwrap()
}

#[test]
fn cem_rectangle_is_exact() {
    // Full-face electrodes: the potential is linear in x, so P1 is exact and
    // V = I (Lx / (s W) + 2 z / W) for unit current I.
    let (lx, w, s, z) = (2.0, 0.5, 3.0, 0.07);
    let mesh = rectangle(7, 3, lx, w);
    let e = mesh.n_elements();
    let p = Protocol::new(2, vec![[0, 1]], vec![vec![[0, 1]]]).unwrap();
    let f = ForwardModel::new(mesh, p, Some(&[z])).unwrap();
    let v = f.solve(&vec![s; e]).unwrap()[0];
    let exact = lx / (s * w) + 2.0 * z / w;
    assert!((v - exact).abs() <= 1e-10 * exact, "{v} vs {exact}");
}

#[test]
fn dictionary_equals_direct_solves() {
    let mesh = ring_disk(4, 16).unwrap();
    let e = mesh.n_elements();
    let f = ForwardModel::new(mesh, Protocol::opposite_adjacent(16).unwrap(), None).unwrap();
    let d = f.dictionary(&vec![1.0; e], 1000.0).unwrap();
    let m = f.n_meas();
    for k in [0, 7, e / 2, e - 1] {
        let mut s = vec![1.0; e];
        s[k] = 1000.0;
        let v = f.solve(&s).unwrap();
        let scale = v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        for (a, b) in v.iter().zip(&d[k * m..(k + 1) * m]) {
            assert!((a - b).abs() <= 1e-9 * scale, "element {k}: {a} vs {b}");
        }
    }
}

#[test]
fn jacobian_matches_central_differences() {
    let mesh = ring_disk(3, 8).unwrap();
    let e = mesh.n_elements();
    let f = ForwardModel::new(mesh, Protocol::opposite_adjacent(8).unwrap(), None).unwrap();
    let sigma: Vec<f64> = (0..e).map(|k| 1.0 + 0.3 * ((k * 7) % 5) as f64).collect();
    let j = f.jacobian(&sigma).unwrap();
    let m = f.n_meas();
    let h = 1e-5;
    for k in [0, 5, e - 1] {
        let (mut sp, mut sm) = (sigma.clone(), sigma.clone());
        sp[k] += h;
        sm[k] -= h;
        let (vp, vm) = (f.solve(&sp).unwrap(), f.solve(&sm).unwrap());
        let col: Vec<f64> = (0..m).map(|r| j[r * e + k]).collect();
        let scale = col.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        for r in 0..m {
            let fd = (vp[r] - vm[r]) / (2.0 * h);
            assert!(
                (fd - col[r]).abs() <= 1e-6 * scale,
                "J[{r},{k}] {} vs {fd}",
                col[r]
            );
        }
    }
}

#[test]
fn bad_conductivity_is_an_error() {
    let mesh = ring_disk(2, 8).unwrap();
    let e = mesh.n_elements();
    let f = ForwardModel::new(mesh, Protocol::adjacent(8).unwrap(), None).unwrap();
    assert!(f.solve(&vec![1.0; e - 1]).is_err());
    let mut s = vec![1.0; e];
    s[3] = f64::NAN;
    assert!(f.solve(&s).is_err());
    s[3] = -1.0;
    assert!(f.solve(&s).is_err());
    assert!(f.solve_many(&vec![1.0; e + 1], Some(2)).is_err());
    assert!(ForwardModel::new(
        ring_disk(2, 8).unwrap(),
        Protocol::adjacent(8).unwrap(),
        Some(&[0.1])
    )
    .is_err());
}
