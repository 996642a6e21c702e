"""The paper's emission: the normalised positive part of the reconstruction H y."""

from __future__ import annotations

import numpy as np

from .. import _core

#: Default floor of the normalised (H y)_+ (so that every state keeps a path).
DEFAULT_FLOOR = 1e-12


def paper_log_emission(recon, log_pi, floor: float = DEFAULT_FLOOR, sign: float = 1.0):
    """log E_it = log(((H y_t)_+)_i / ||(H y_t)_+||_1) - log pi_i, floored; (T, M).

    ``recon`` holds H y_t per frame (T, M). The paper's p_Z(y_t) factor is left out: it is
    the same for every state at time t.
    """
    return _core.paper_log_emission(
        np.ascontiguousarray(recon, dtype=np.float64), log_pi, float(floor), float(sign)
    )
