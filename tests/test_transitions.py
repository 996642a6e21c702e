"""The HMM's transitions: the paper's neighbour rule, its stationary distribution, the
Gaussian walk.

Independent references, computed here: an element adjacency from the element-node
incidence (``checks.incidence_adjacency``: edge OR node), the neighbour rule's closed-form
stationary distribution from those degrees and numpy's eigenvector, the Gaussian weights
from the centroids.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from checks import incidence_adjacency

import eittrack_rs as et
from eittrack_rs import _core


@pytest.fixture(scope="module")
def mesh(paper_inverse_mesh):
    return paper_inverse_mesh


def test_neighbour_transition_structure(mesh):
    """Against the adjacency computed here from the element-node incidence: columns sum to
    1, nnz = E + sum of degrees, P[i, j] = 1 / (d_j + 1) on the closed neighbourhood."""
    p = et.transition_matrix(mesh)
    assert sp.issparse(p) and p.format == "csc" and p.shape == (mesh.n_elements,) * 2
    s = incidence_adjacency(mesh)
    deg = s.sum(axis=0)
    np.testing.assert_allclose(np.asarray(p.sum(axis=0)).ravel(), 1.0, atol=1e-12)
    assert p.nnz == mesh.n_elements + deg.sum()
    expected = (s | np.eye(mesh.n_elements, dtype=bool)) / (deg + 1.0)[None, :]
    np.testing.assert_allclose(p.toarray(), expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(mesh.adjacency().toarray() != 0, s)


def test_stationary_distribution_closed_form(mesh):
    """pi_j = (d_j + 1) / sum_k (d_k + 1) (degrees from the incidence here) vs the package's
    closed form, the Rust power iteration and numpy's eigenvector for eigenvalue 1; P pi = pi.
    The power iteration stops at an L1 step below 1e-15: 1e-12 is ample."""
    dense_p = et.transition_matrix(mesh).toarray()
    deg = incidence_adjacency(mesh).sum(axis=0)
    pi = (deg + 1.0) / (deg + 1.0).sum()
    np.testing.assert_allclose(_core.neighbour_stationary(mesh), pi, rtol=0, atol=1e-15)
    np.testing.assert_allclose(_core.Transition.neighbour(mesh).stationary(), pi, atol=1e-12)
    w, v = np.linalg.eig(dense_p)
    k = int(np.argmin(np.abs(w - 1.0)))
    assert abs(w[k] - 1.0) < 1e-12
    eig = np.real(v[:, k])
    np.testing.assert_allclose(eig / eig.sum(), pi, atol=1e-12)
    np.testing.assert_allclose(dense_p @ pi, pi, atol=1e-15)
    # on a structured mesh too
    ring = et.ring_disk_mesh(4, 16)
    deg = incidence_adjacency(ring).sum(axis=0)
    np.testing.assert_allclose(
        _core.Transition.neighbour(ring).stationary(), (deg + 1.0) / (deg + 1.0).sum(), atol=1e-12
    )


@pytest.mark.parametrize("step", [0.1, 0.25])
def test_gaussian_transition(mesh, step):
    """step=s: weights exp(-|c_i - c_j|^2 / (2 s^2)) within 3 s (recomputed here from the
    centroids), columns normalised to 1 (1e-12), sparse (well under E^2 entries)."""
    p = et.transition_matrix(mesh, step=step)
    e = mesh.n_elements
    assert sp.issparse(p) and p.shape == (e, e)
    np.testing.assert_allclose(np.asarray(p.sum(axis=0)).ravel(), 1.0, atol=1e-12)
    assert p.nnz < 0.7 * e * e
    c = mesh.centroids
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
    w = np.where(d2 <= (3.0 * step) ** 2, np.exp(-d2 / (2 * step**2)), 0.0)
    np.testing.assert_allclose(p.toarray(), w / w.sum(axis=0), rtol=0, atol=1e-12)
    assert (p.diagonal() > 0).all()
    with pytest.raises(ValueError, match="step"):
        et.transition_matrix(mesh, step=-1.0)
