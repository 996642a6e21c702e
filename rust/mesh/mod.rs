//! Triangle meshes with electrodes: validation, geometry and element adjacency.

mod disk;

pub use disk::ring_disk;

use crate::error::{Error, Result};
use std::collections::HashMap;

/// A 2-D triangle mesh with electrodes given as sets of node indices.
///
/// One node is a point electrode; two or more boundary nodes form a complete-electrode-model
/// electrode over the boundary edges whose both ends belong to the set.
#[derive(Debug, Clone)]
pub struct Mesh {
    nodes: Vec<[f64; 2]>,
    elements: Vec<[usize; 3]>,
    electrodes: Vec<Vec<usize>>,
    /// For CEM electrodes: the boundary edges (node pairs) that carry the electrode.
    electrode_edges: Vec<Vec<[usize; 2]>>,
    areas: Vec<f64>,
    /// The elements whose vertices 1 and 2 were swapped on input (ascending).
    reoriented: Vec<usize>,
}

impl Mesh {
    /// Validates and builds a mesh. Clockwise triangles are re-ordered to counter-clockwise
    /// (two vertices swapped; element indices are kept), since every element matrix and
    /// area below assumes a positive orientation; `n_reoriented` reports how many.
    pub fn new(
        nodes: Vec<[f64; 2]>,
        elements: Vec<[usize; 3]>,
        electrodes: Vec<Vec<usize>>,
    ) -> Result<Self> {
        let n = nodes.len();
        if n < 3 {
            return Err(Error::arg(
                "nodes",
                format!("expected at least 3 nodes, got {n}"),
            ));
        }
        if let Some(i) = nodes
            .iter()
            .position(|p| !p[0].is_finite() || !p[1].is_finite())
        {
            return Err(Error::arg(
                "nodes",
                format!("node {i} has a non-finite coordinate"),
            ));
        }
        if elements.is_empty() {
            return Err(Error::arg(
                "elements",
                "expected at least one triangle, got 0",
            ));
        }
        let mut elements = elements;
        let mut areas = Vec::with_capacity(elements.len());
        let mut reoriented = Vec::new();
        let scale = bounding_scale(&nodes);
        for (e, tri) in elements.iter_mut().enumerate() {
            for &v in tri.iter() {
                if v >= n {
                    return Err(Error::arg(
                        "elements",
                        format!("element {e} refers to node {v}, but there are {n} nodes"),
                    ));
                }
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return Err(Error::arg(
                    "elements",
                    format!("element {e} repeats a node: {tri:?}"),
                ));
            }
            let a = signed_area(&nodes, tri);
            if a.abs() <= 1e-14 * scale * scale {
                return Err(Error::arg(
                    "elements",
                    format!("element {e} is degenerate (area {a:e})"),
                ));
            }
            if a < 0.0 {
                tri.swap(1, 2);
                reoriented.push(e);
            }
            areas.push(a.abs());
        }
        let mut degree = vec![0usize; n];
        for tri in &elements {
            for &v in tri {
                degree[v] += 1;
            }
        }
        if let Some(i) = degree.iter().position(|&d| d == 0) {
            return Err(Error::arg(
                "nodes",
                format!("node {i} belongs to no element (the system would be singular)"),
            ));
        }
        // Elements sharing a node are neighbours: a node of d elements adds up to d^2
        // entries to the adjacency (and the neighbour transition), quadratic for a fan.
        let pairs = degree
            .iter()
            .fold(0usize, |a, &d| a.saturating_add(d.saturating_mul(d)));
        crate::error::ensure_fits("elements", pairs, 4 * std::mem::size_of::<usize>())?;
        let boundary = boundary_edges(&elements)?;
        let electrode_edges = validate_electrodes(&electrodes, &boundary, n)?;
        let mesh = Mesh {
            nodes,
            elements,
            electrodes,
            electrode_edges,
            areas,
            reoriented,
        };
        mesh.check_connected()?;
        Ok(mesh)
    }

    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }
    pub fn n_elements(&self) -> usize {
        self.elements.len()
    }
    pub fn n_electrodes(&self) -> usize {
        self.electrodes.len()
    }
    pub fn nodes(&self) -> &[[f64; 2]] {
        &self.nodes
    }
    pub fn elements(&self) -> &[[usize; 3]] {
        &self.elements
    }
    pub fn electrodes(&self) -> &[Vec<usize>] {
        &self.electrodes
    }
    pub fn electrode_edges(&self, l: usize) -> &[[usize; 2]] {
        &self.electrode_edges[l]
    }
    pub fn areas(&self) -> &[f64] {
        &self.areas
    }
    pub fn n_reoriented(&self) -> usize {
        self.reoriented.len()
    }
    /// The elements re-ordered to counter-clockwise on input: with them swapped back, the
    /// elements are the input again (what a pickled mesh is rebuilt from).
    pub fn reoriented(&self) -> &[usize] {
        &self.reoriented
    }
    /// True when every electrode is a single node (point-electrode model).
    pub fn is_point_electrode(&self) -> bool {
        self.electrodes.iter().all(|e| e.len() == 1)
    }
    /// True when no electrode is a single node (complete electrode model).
    pub fn is_cem(&self) -> bool {
        self.electrodes.iter().all(|e| e.len() >= 2)
    }

    pub fn centroids(&self) -> Vec<[f64; 2]> {
        self.elements
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| self.nodes[v]);
                [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0]
            })
            .collect()
    }

    /// The boundary edges (edges of exactly one triangle), each as an ordered node pair.
    pub fn boundary_edges(&self) -> Vec<[usize; 2]> {
        // The mesh was validated, so this cannot fail.
        boundary_edges(&self.elements).unwrap_or_default()
    }

    /// Element adjacency as sorted neighbour lists: elements sharing an edge OR a node.
    pub fn adjacency(&self) -> Vec<Vec<usize>> {
        let mut node_elems: Vec<Vec<usize>> = vec![Vec::new(); self.nodes.len()];
        for (e, tri) in self.elements.iter().enumerate() {
            for &v in tri {
                node_elems[v].push(e);
            }
        }
        self.elements
            .iter()
            .enumerate()
            .map(|(e, tri)| {
                let mut nb: Vec<usize> = tri
                    .iter()
                    .flat_map(|&v| node_elems[v].iter().copied())
                    .filter(|&k| k != e)
                    .collect();
                nb.sort_unstable();
                nb.dedup();
                nb
            })
            .collect()
    }

    fn check_connected(&self) -> Result<()> {
        let adj = self.adjacency();
        let mut seen = vec![false; adj.len()];
        let mut stack = vec![0];
        seen[0] = true;
        let mut count = 1;
        while let Some(e) = stack.pop() {
            for &k in &adj[e] {
                if !seen[k] {
                    seen[k] = true;
                    count += 1;
                    stack.push(k);
                }
            }
        }
        if count != adj.len() {
            let first = seen.iter().position(|s| !s).unwrap_or(0);
            return Err(Error::arg(
                "elements",
                format!(
                    "the mesh is not connected: element {first} cannot be reached from element 0 \
                     (the system would be singular)"
                ),
            ));
        }
        Ok(())
    }
}

fn signed_area(nodes: &[[f64; 2]], tri: &[usize; 3]) -> f64 {
    let [a, b, c] = tri.map(|v| nodes[v]);
    0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]))
}

fn bounding_scale(nodes: &[[f64; 2]]) -> f64 {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in nodes {
        for d in 0..2 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (hi[0] - lo[0]).max(hi[1] - lo[1]).max(f64::MIN_POSITIVE)
}

fn boundary_edges(elements: &[[usize; 3]]) -> Result<Vec<[usize; 2]>> {
    let mut count: HashMap<(usize, usize), (usize, [usize; 2])> = HashMap::new();
    for tri in elements {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            count.entry(key).or_insert((0, [a, b])).0 += 1;
        }
    }
    let mut edges = Vec::new();
    for (key, (c, edge)) in count {
        match c {
            1 => edges.push(edge),
            2 => {}
            _ => {
                return Err(Error::arg(
                    "elements",
                    format!(
                        "edge ({}, {}) belongs to {c} triangles (not a 2-D manifold mesh)",
                        key.0, key.1
                    ),
                ))
            }
        }
    }
    edges.sort_unstable();
    Ok(edges)
}

fn validate_electrodes(
    electrodes: &[Vec<usize>],
    boundary: &[[usize; 2]],
    n_nodes: usize,
) -> Result<Vec<Vec<[usize; 2]>>> {
    if electrodes.len() < 2 {
        return Err(Error::arg(
            "electrodes",
            format!("expected at least 2 electrodes, got {}", electrodes.len()),
        ));
    }
    let mut on_boundary = vec![false; n_nodes];
    for e in boundary {
        on_boundary[e[0]] = true;
        on_boundary[e[1]] = true;
    }
    let mut owner: Vec<Option<usize>> = vec![None; n_nodes];
    let mut all_edges = Vec::with_capacity(electrodes.len());
    for (l, el) in electrodes.iter().enumerate() {
        if el.is_empty() {
            return Err(Error::arg(
                "electrodes",
                format!("electrode {l} has no nodes"),
            ));
        }
        for &v in el {
            if v >= n_nodes {
                return Err(Error::arg(
                    "electrodes",
                    format!("electrode {l} refers to node {v}, but there are {n_nodes} nodes"),
                ));
            }
            if !on_boundary[v] {
                return Err(Error::arg(
                    "electrodes",
                    format!("electrode {l}: node {v} is not on the boundary"),
                ));
            }
            if let Some(k) = owner[v] {
                return Err(Error::arg(
                    "electrodes",
                    if k == l {
                        format!("electrode {l} repeats node {v}")
                    } else {
                        format!("node {v} belongs to electrodes {k} and {l}")
                    },
                ));
            }
            owner[v] = Some(l);
        }
        let edges: Vec<[usize; 2]> = if el.len() == 1 {
            Vec::new()
        } else {
            boundary
                .iter()
                .filter(|e| owner[e[0]] == Some(l) && owner[e[1]] == Some(l))
                .copied()
                .collect()
        };
        if el.len() >= 2 {
            if let Some(&v) = el
                .iter()
                .find(|&&v| !edges.iter().any(|e| e[0] == v || e[1] == v))
            {
                return Err(Error::arg(
                    "electrodes",
                    format!(
                        "electrode {l}: node {v} is on no boundary edge between the electrode's \
                         nodes (a CEM electrode must cover consecutive boundary nodes)"
                    ),
                ));
            }
        }
        all_edges.push(edges);
    }
    Ok(all_edges)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> (Vec<[f64; 2]>, Vec<[usize; 3]>) {
        (
            vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    #[test]
    fn clockwise_triangles_are_reoriented() {
        let (n, _) = square();
        let m = Mesh::new(n, vec![[0, 2, 1], [0, 2, 3]], vec![vec![0], vec![2]]).unwrap();
        assert_eq!(m.n_reoriented(), 1);
        assert_eq!(m.reoriented(), [0]);
        assert!(m.areas().iter().all(|&a| (a - 0.5).abs() < 1e-15));
    }

    #[test]
    fn rejects_bad_input() {
        let (n, t) = square();
        type Case = (Vec<[usize; 3]>, Vec<Vec<usize>>, &'static str);
        let cases: Vec<Case> = vec![
            (vec![[0, 1, 7]], vec![vec![0], vec![1]], "elements"),
            (vec![[0, 1, 1]], vec![vec![0], vec![1]], "elements"),
            (t.clone(), vec![vec![0]], "electrodes"),
            (t.clone(), vec![vec![0], vec![0]], "electrodes"),
            (t.clone(), vec![vec![0], vec![9]], "electrodes"),
        ];
        for (els, elec, arg) in cases {
            match Mesh::new(n.clone(), els, elec) {
                Err(Error::InvalidArgument { arg: a, .. }) => assert_eq!(a, arg),
                other => panic!("expected an error on {arg}, got {other:?}"),
            }
        }
        let mut deg = n.clone();
        deg[2] = [2.0, 0.0];
        assert!(Mesh::new(deg, vec![[0, 1, 2]], vec![vec![0], vec![1]]).is_err());
    }

    #[test]
    fn interior_electrode_node_is_rejected() {
        let m = ring_disk(4, 8).unwrap();
        let e = Mesh::new(
            m.nodes().to_vec(),
            m.elements().to_vec(),
            vec![vec![0], vec![m.electrodes()[1][0]]],
        );
        assert!(matches!(e, Err(Error::InvalidArgument { ref arg, .. }) if arg == "electrodes"));
    }

    #[test]
    fn adjacency_counts_node_neighbours() {
        let (n, t) = square();
        let m = Mesh::new(n, t, vec![vec![0], vec![2]]).unwrap();
        assert_eq!(m.adjacency(), vec![vec![1], vec![0]]);
        assert_eq!(m.boundary_edges().len(), 4);
    }
}
