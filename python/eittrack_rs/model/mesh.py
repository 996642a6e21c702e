"""Meshes: the validated Rust mesh with pyEIT interop, scipy adjacency and disk generators."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import _core
from .._validate import index_array, positive_scalar, real_array


class Mesh(_core.Mesh):
    """A 2-D triangle mesh with electrodes.

    Parameters
    ----------
    nodes : (N, 2) float array of coordinates.
    elements : (E, 3) int array of node indices. Clockwise triangles are re-ordered to
        counter-clockwise (element indices are kept); ``n_reoriented`` says how many were.
    electrodes : one node-index array per electrode: one node is a point electrode, two or
        more consecutive boundary nodes a complete-electrode-model electrode.

    Invalid input (indices out of range or repeated, zero-area triangles, electrode nodes off
    the boundary, fewer than 2 electrodes, unused nodes, a disconnected mesh) raises
    ``ValueError`` naming the argument.
    """

    def __new__(cls, nodes, elements, electrodes):
        nodes = real_array("nodes", nodes, ndim=2)
        elements = index_array("elements", elements, ndim=2)
        if isinstance(electrodes, np.ndarray) and electrodes.ndim == 1:
            electrodes = [[int(v)] for v in index_array("electrodes", electrodes)]
        elec = [index_array("electrodes", np.atleast_1d(e), ndim=1).tolist() for e in electrodes]
        return super().__new__(cls, nodes, elements, elec)

    @classmethod
    def from_pyeit(cls, m) -> Mesh:
        """From a ``pyeit.mesh.PyEITMesh``: its nodes, elements and point electrodes ``el_pos``."""
        if isinstance(m, Mesh):
            return m
        for attr in ("node", "element", "el_pos"):
            if not hasattr(m, attr):
                raise TypeError(f"m: expected a PyEITMesh (with .{attr}), got {type(m).__name__}")
        node = np.asarray(m.node)
        return cls(node[:, :2], m.element, [[int(i)] for i in np.asarray(m.el_pos)])

    def adjacency(self) -> sp.csr_matrix:
        """S (E, E): S[i, j] = 1 when elements i != j share an edge or a node."""
        indptr, indices = self.adjacency_csr()
        e = self.n_elements
        return sp.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(e, e))

    def refined(self, levels: int = 1) -> Mesh:
        """The mesh uniformly refined ``levels`` times: each triangle split into four by its
        edge midpoints (4^levels times the elements, the same domain and electrodes).

        Children of element ``k`` are elements ``4k .. 4k + 3`` of the next level (so the
        parent of element ``i`` after ``levels`` refinements is ``i // 4**levels``); nodes
        keep their indices and midpoints follow. A point electrode stays its node; a
        complete-electrode-model electrode also takes the midpoints of its boundary edges.
        Midpoints of boundary edges lie on the chord (a curved boundary is not re-fitted).
        """
        if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 0:
            raise ValueError(f"levels: expected a non-negative integer, got {levels!r}")
        nodes, tri = self.nodes, self.elements
        electrodes = [list(e) for e in self.electrodes]
        if self.n_elements * 4 ** int(levels) > MAX_REFINED_ELEMENTS:
            raise ValueError(
                f"levels: {levels} refinements of {self.n_elements} elements exceed "
                f"{MAX_REFINED_ELEMENTS} elements"
            )
        for _ in range(int(levels)):
            nodes, tri, electrodes = _split_triangles(nodes, tri, electrodes)
        return Mesh(nodes, tri, electrodes)

    def __repr__(self) -> str:
        kind = "point" if all(len(e) == 1 for e in self.electrodes) else "CEM"
        return (
            f"Mesh({self.n_nodes} nodes, {self.n_elements} elements, "
            f"{self.n_electrodes} {kind} electrodes)"
        )


#: The largest mesh ``Mesh.refined`` makes (about 0.5 GB of Rust mesh and adjacency).
MAX_REFINED_ELEMENTS = 4_000_000


def _split_triangles(nodes: np.ndarray, tri: np.ndarray, electrodes: list):
    """One red refinement step (see ``Mesh.refined``)."""
    n = len(nodes)
    edges = np.sort(np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1), axis=2)
    uniq, inv, count = np.unique(
        edges.reshape(-1, 2), axis=0, return_inverse=True, return_counts=True
    )
    mid = n + inv.reshape(-1, 3)  # midpoint nodes of edges (0,1), (1,2), (2,0)
    a, b, c = tri.T
    ab, bc, ca = mid.T
    children = np.stack(
        [np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))],
        axis=1,
    ).reshape(-1, 3)
    new_nodes = np.vstack([nodes, nodes[uniq].mean(axis=1)])
    boundary = {tuple(e): n + k for k, e in enumerate(uniq) if count[k] == 1}
    out = []
    for e in electrodes:
        members = set(e)
        extra = [
            m for (u, v), m in boundary.items() if len(e) > 1 and u in members and v in members
        ]
        out.append(list(e) + extra)
    return new_nodes, children, out


def as_mesh(mesh) -> Mesh:
    """Accepts our Mesh, a core mesh or a pyEIT mesh."""
    if isinstance(mesh, Mesh):
        return mesh
    if isinstance(mesh, _core.Mesh):
        return Mesh(mesh.nodes, mesh.elements, mesh.electrodes)
    return Mesh.from_pyeit(mesh)


def as_state_mesh(state_mesh, mesh: Mesh) -> Mesh:
    """``state_mesh`` as a :class:`Mesh` whose electrodes are ``mesh``'s: the frames are
    measured on ``mesh``'s, so a state mesh with another count would read them with another
    protocol (its error named, not a frame width that does not match)."""
    sm = as_mesh(state_mesh)
    if sm.n_electrodes != mesh.n_electrodes:
        raise ValueError(
            f"state_mesh: expected {mesh.n_electrodes} electrodes (as mesh), got {sm.n_electrodes}"
        )
    return sm


def electrode_angles(n_electrodes: int) -> np.ndarray:
    """pyEIT's electrode angles on the unit circle: electrode 0 at (-1, 0), then clockwise."""
    return np.pi - 2.0 * np.pi * np.arange(n_electrodes) / n_electrodes


def disk_mesh(
    n_electrodes: int = 16,
    h0: float = 0.1,
    electrode_width: float | None = None,
    *,
    seed: int = 0,
) -> Mesh:
    """The unit disk meshed by pyEIT's distmesh, with ``n_electrodes`` equispaced electrodes
    at pyEIT's positions.

    ``electrode_width=None`` gives point electrodes (pyEIT's ``el_pos``); a width (arc length
    on the unit circle, i.e. radians) gives complete-electrode-model electrodes, each the
    boundary nodes on its arc (fixed points along the arc, spaced at most ``h0``).
    distmesh draws random numbers; ``seed`` fixes them, leaving numpy's global state as it was
    (the disk's uniform size function rejects no point, so the mesh itself is the same for
    every seed: checked at h0 0.09-0.212, with and without CEM electrodes).
    """
    import pyeit.mesh as pm

    if isinstance(n_electrodes, bool) or not isinstance(n_electrodes, (int, np.integer)):
        raise TypeError(f"n_electrodes: expected an int, got {type(n_electrodes).__name__}")
    if n_electrodes < 2:
        raise ValueError(f"n_electrodes: expected at least 2, got {n_electrodes}")
    h0 = positive_scalar("h0", h0)
    angles = electrode_angles(int(n_electrodes))
    p_fix = None
    if electrode_width is not None:
        w = positive_scalar("electrode_width", electrode_width)
        if w * n_electrodes >= 2 * np.pi:
            raise ValueError(
                f"electrode_width: {n_electrodes} electrodes of width {w} overlap on the circle"
            )
        k = max(2, int(np.ceil(w / h0)) + 1)
        offsets = np.linspace(-w / 2, w / 2, k)
        arcs = angles[:, None] + offsets[None, :]
        p_fix = np.stack([np.cos(arcs.ravel()), np.sin(arcs.ravel())], axis=1)
    # pyEIT's distmesh draws from numpy's global generator: seed it, then put it back.
    state = np.random.get_state()  # noqa: NPY002
    try:
        np.random.seed(seed)  # noqa: NPY002
        m = pm.create(int(n_electrodes), h0=h0, p_fix=p_fix)
    finally:
        np.random.set_state(state)  # noqa: NPY002
    if electrode_width is None:
        return Mesh.from_pyeit(m)
    node = np.asarray(m.node)[:, :2]
    electrodes = []
    for a in angles:
        d = np.abs(np.angle(np.exp(1j * (np.arctan2(node[:, 1], node[:, 0]) - a))))
        on_arc = (d <= w / 2 + 1e-9) & (np.hypot(node[:, 0], node[:, 1]) > 1 - 1e-6)
        electrodes.append(np.flatnonzero(on_arc))
    return Mesh(node, m.element, electrodes)


def ring_disk_mesh(n_rings: int, n_electrodes: int = 16) -> Mesh:
    """A structured unit-disk mesh of 6 n_rings^2 triangles (any size, no mesh generator):
    for benchmarks and convergence studies. Point electrodes sit on the boundary nodes nearest
    to pyEIT's electrode angles."""
    m = _core.ring_disk(int(n_rings), int(n_electrodes))
    return Mesh(m.nodes, m.elements, m.electrodes)
