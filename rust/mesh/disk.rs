//! A structured unit-disk mesh for benchmarks and convergence studies at any size, without
//! a mesh generator: concentric rings of 6k nodes, neighbouring rings zipped into triangles.

use super::Mesh;
use crate::error::{Error, Result};
use std::f64::consts::PI;

/// The unit disk with `n_rings` rings (6 n_rings^2 triangles) and `n_electrodes` point
/// electrodes on the boundary node nearest to pyEIT's electrode angles (electrode 0 at
/// (-1, 0), numbered clockwise, as `pyeit.mesh.create` places them).
pub fn ring_disk(n_rings: usize, n_electrodes: usize) -> Result<Mesh> {
    if n_rings < 1 {
        return Err(Error::arg("n_rings", "expected at least 1 ring, got 0"));
    }
    if n_electrodes < 2 || n_electrodes > 6 * n_rings {
        return Err(Error::arg(
            "n_electrodes",
            format!(
                "expected 2..={} electrodes for {n_rings} rings, got {n_electrodes}",
                6 * n_rings
            ),
        ));
    }
    // 6 n^2 triangles and about 3 n^2 nodes, with the mesh's own tables several times over.
    let elements = crate::error::checked_count("n_rings", &[6, n_rings, n_rings])?;
    crate::error::ensure_fits("n_rings", elements, 16 * std::mem::size_of::<[usize; 3]>())?;
    let mut nodes = vec![[0.0, 0.0]];
    let ring_start = |k: usize| if k == 0 { 0 } else { 1 + 3 * k * (k - 1) };
    for k in 1..=n_rings {
        let r = k as f64 / n_rings as f64;
        let m = 6 * k;
        for j in 0..m {
            let t = 2.0 * PI * j as f64 / m as f64;
            nodes.push([r * t.cos(), r * t.sin()]);
        }
    }
    let mut elements = Vec::with_capacity(6 * n_rings * n_rings);
    for j in 0..6 {
        elements.push([0, 1 + j, 1 + (j + 1) % 6]);
    }
    for k in 2..=n_rings {
        let (s_in, m_in) = (ring_start(k - 1), 6 * (k - 1));
        let (s_out, m_out) = (ring_start(k), 6 * k);
        let (mut i, mut j) = (0, 0);
        while i < m_in || j < m_out {
            // Advance along whichever ring has the next node at the smaller angle.
            let next_in = (i + 1) as f64 / m_in as f64;
            let next_out = (j + 1) as f64 / m_out as f64;
            if j < m_out && (i == m_in || next_out <= next_in) {
                elements.push([s_in + i % m_in, s_out + j, s_out + (j + 1) % m_out]);
                j += 1;
            } else {
                elements.push([s_in + i % m_in, s_out + j % m_out, s_in + (i + 1) % m_in]);
                i += 1;
            }
        }
    }
    let m = 6 * n_rings;
    let s = ring_start(n_rings);
    let electrodes = (0..n_electrodes)
        .map(|l| {
            let angle = PI - 2.0 * PI * l as f64 / n_electrodes as f64;
            let j = (angle.rem_euclid(2.0 * PI) / (2.0 * PI) * m as f64).round() as usize % m;
            vec![s + j]
        })
        .collect();
    Mesh::new(nodes, elements, electrodes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_disk_covers_the_polygon() {
        for n in [1, 2, 5, 12] {
            let m = ring_disk(n, 6).unwrap();
            assert_eq!(m.n_elements(), 6 * n * n);
            // The triangles tile the inscribed 6n-gon exactly.
            let polygon = 0.5 * (6 * n) as f64 * (2.0 * PI / (6 * n) as f64).sin();
            let total: f64 = m.areas().iter().sum();
            assert!((total - polygon).abs() < 1e-12, "{total} vs {polygon}");
            assert_eq!(m.boundary_edges().len(), 6 * n);
        }
    }
}
