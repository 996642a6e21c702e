"""The one-step regularised reconstruction H of the paper (JAC), from the Jacobian of the
inverse mesh."""

from __future__ import annotations

import numpy as np

from .. import _core
from .._validate import positive_scalar, real_array
from .forward import ForwardModel
from .mesh import as_mesh
from .protocol import as_protocol

#: Default regularisation weight; the paper does not state its lambda. ``eittrack experiment
#: --tune`` picks one per SNR and method on a separate seed.
DEFAULT_LAM = 1e-2


def model_and_protocol(mesh, protocol):
    m = as_mesh(mesh)
    return m, as_protocol(protocol, m.n_electrodes)


def matrix_arg(name: str, a, shape: tuple[int, int]) -> np.ndarray:
    arr = real_array(name, a, ndim=2)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def jacobian_for(mesh, protocol) -> np.ndarray:
    """dv/dsigma at sigma0 = 1 on the (inverse) mesh."""
    return ForwardModel(mesh, protocol).jacobian(1.0)


def jac_matrix(J, lam: float = DEFAULT_LAM, p: float = 0.5) -> np.ndarray:
    """H = (J^T J + lam diag(J^T J)^p)^-1 J^T, (E, n_meas), by a Cholesky solve."""
    j = real_array("J", J, ndim=2)
    return _core.jac_matrix(j, positive_scalar("lam", lam), float(p))


def reconstruction_for(mesh, protocol, H, lam) -> np.ndarray:
    m, prot = model_and_protocol(mesh, protocol)
    if H is None:
        return jac_matrix(jacobian_for(m, prot), lam)
    return matrix_arg("H", H, (m.n_elements, prot.n_meas))
