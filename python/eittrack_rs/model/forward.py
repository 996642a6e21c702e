"""The FEM forward model: voltages, Jacobian and the single-element dictionary."""

from __future__ import annotations

import numpy as np

from .. import _core
from .._validate import positive_scalar, real_array
from .mesh import as_mesh
from .protocol import as_protocol


class ForwardModel(_core.ForwardModel):
    """P1 finite elements on ``mesh`` for ``protocol`` (None: the paper's opposite-adjacent).

    Point electrodes (single nodes) give the point-electrode model, pyEIT-compatible; node
    sets give the complete electrode model with ``contact_impedance`` (scalar or one per
    electrode, default 0.01 Ohm m^2). Giving a contact impedance for point electrodes raises.
    The stiffness pattern and its symbolic Cholesky factorisation are computed once here and
    reused for every conductivity.
    """

    def __new__(cls, mesh, protocol=None, contact_impedance=None):
        mesh = as_mesh(mesh)
        protocol = as_protocol(protocol, mesh.n_electrodes)
        z = None
        if contact_impedance is not None:
            z = np.atleast_1d(real_array("contact_impedance", contact_impedance))
            if z.ndim != 1:
                raise ValueError(f"contact_impedance: expected a scalar or (L,), got {z.shape}")
        self = super().__new__(cls, mesh, protocol, z)
        self.mesh = mesh
        self.protocol = protocol
        return self

    def _sigma(self, name: str, sigma) -> np.ndarray:
        if np.ndim(sigma) == 0:
            return np.full(self.mesh.n_elements, positive_scalar(name, sigma))
        s = real_array(name, sigma, ndim=1)
        if s.shape != (self.mesh.n_elements,):
            raise ValueError(
                f"{name}: expected a scalar or shape ({self.mesh.n_elements},), got {s.shape}"
            )
        return s

    def solve(self, sigma=1.0) -> np.ndarray:
        """Voltages (n_meas,) for conductivity ``sigma`` (scalar or one per element)."""
        return super().solve(self._sigma("sigma", sigma))

    def solve_many(self, sigmas, threads: int | None = None) -> np.ndarray:
        """Voltages (K, n_meas) for each row of ``sigmas`` (K, E); releases the GIL.

        The rows are shared out over ``threads`` threads: None for the package setting
        (``et.set_num_threads``), an int for this call only. The result does not depend on
        it."""
        s = real_array("sigmas", sigmas, ndim=2)
        if s.shape[1] != self.mesh.n_elements:
            raise ValueError(f"sigmas: expected shape (K, {self.mesh.n_elements}), got {s.shape}")
        if threads is not None:
            if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
                raise TypeError(f"threads: expected an int or None, got {threads!r}")
            if threads < 1:
                raise _core.EitError(f"threads: expected at least 1 thread, got {threads}")
            threads = int(threads)
        if s.shape[0] == 0:
            return np.zeros((0, self.n_meas))
        return super().solve_many(s, threads=threads)

    def jacobian(self, sigma=1.0) -> np.ndarray:
        """J (n_meas, E) = dv/dsigma at ``sigma``, by the adjoint method. This is the true
        derivative: pyEIT's ``compute_jac`` returns its negative."""
        return super().jacobian(self._sigma("sigma", sigma))

    def dictionary(self, background=1.0, target=1000.0) -> np.ndarray:
        """(E, n_meas): row k holds the voltages with element k at ``target`` and the others
        at ``background`` (scalar or one per element), by rank-2 updates of one factorisation."""
        return super().dictionary(
            self._sigma("background", background), positive_scalar("target", target)
        )

    def __reduce__(self):
        # The wrapped mesh and protocol themselves (not the core's copies): pickled once,
        # shared with any other object of the same pickle, and rebuilt as given.
        return type(self), (self.mesh, self.protocol, self.contact_impedance), self.__dict__

    @property
    def n_electrodes(self) -> int:
        return self.mesh.n_electrodes

    def __repr__(self) -> str:
        return f"ForwardModel({self.mesh!r}, {self.protocol!r})"
