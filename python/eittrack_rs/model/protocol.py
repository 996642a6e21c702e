"""Measurement protocols, row for row and sign for sign as pyEIT builds them."""

from __future__ import annotations

import numpy as np

from .. import _core
from .._validate import index_array


class Protocol(_core.Protocol):
    """Drive pairs (K, 2) and, per drive pattern, measurement pairs (n_k, 2).

    A drive pair (a, b) injects +1 A into electrode a and takes it out of b; a measurement
    pair (n, m) reads v = U_n - U_m. Voltages are ordered pattern by pattern.
    """

    def __new__(cls, drive_pairs, meas_pairs, n_electrodes: int | None = None):
        drive = index_array("drive_pairs", drive_pairs, ndim=2)
        if drive.shape[1] != 2:
            raise ValueError(f"drive_pairs: expected shape (K, 2), got {drive.shape}")
        meas = [index_array("meas_pairs", np.reshape(m, (-1, 2)), ndim=2) for m in meas_pairs]
        return super().__new__(
            cls, drive.tolist(), [m.tolist() for m in meas], n_electrodes=n_electrodes
        )

    @classmethod
    def _std(cls, n_electrodes: int, dist_exc: int, step_meas: int) -> Protocol:
        p = _core.Protocol.pyeit_std(int(n_electrodes), int(dist_exc), int(step_meas))
        return cls(p.drive_pairs, p.meas_pairs, n_electrodes=p.n_electrodes)

    @classmethod
    def opposite_adjacent(cls, n_electrodes: int = 16) -> Protocol:
        """The paper's protocol, pyEIT's ``create(L, dist_exc=L//2, step_meas=1, "std")``:
        opposite drive, adjacent measurement, pairs touching a driven electrode dropped."""
        if int(n_electrodes) % 2:
            raise ValueError(
                f"n_electrodes: opposite drive needs an even count, got {n_electrodes}"
            )
        return cls._std(n_electrodes, int(n_electrodes) // 2, 1)

    @classmethod
    def adjacent(cls, n_electrodes: int = 16) -> Protocol:
        """Adjacent drive (i, i+1), adjacent measurement (j+1, j), driven pairs dropped
        (208 rows for 16 electrodes: EIDORS's {ad},{ad} without measurements on current
        electrodes, pyEIT's ``create(L, 1, 1, "std")``)."""
        return cls._std(n_electrodes, 1, 1)

    @classmethod
    def from_pyeit(cls, p) -> Protocol:
        """From a ``pyeit.eit.protocol.PyEITProtocol`` (``ex_mat``, ``meas_mat``)."""
        if isinstance(p, Protocol):
            return p
        if not (hasattr(p, "ex_mat") and hasattr(p, "meas_mat")):
            raise TypeError(f"p: expected a PyEITProtocol, got {type(p).__name__}")
        ex = np.asarray(p.ex_mat)
        meas = np.asarray(p.meas_mat)
        if meas.ndim == 3:
            per = [meas[k] for k in range(meas.shape[0])]
        else:  # rows (n, m, pattern) in newer pyEIT versions
            per = [meas[meas[:, 2] == k, :2] for k in range(ex.shape[0])]
        n_el = getattr(p, "n_el", None)
        return cls(ex, per, n_electrodes=None if n_el is None else int(n_el))

    def __repr__(self) -> str:
        return f"Protocol({len(self.drive_pairs)} drive patterns, {self.n_meas} measurements)"


def as_protocol(protocol, n_electrodes: int) -> Protocol:
    """None means the paper's protocol for the mesh's electrodes."""
    if protocol is None:
        return Protocol.opposite_adjacent(n_electrodes)
    if isinstance(protocol, Protocol):
        return protocol
    if isinstance(protocol, _core.Protocol):
        return Protocol(protocol.drive_pairs, protocol.meas_pairs, protocol.n_electrodes)
    return Protocol.from_pyeit(protocol)
