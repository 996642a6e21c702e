"""One thread for the small dense linear algebra the package does in numpy and scikit-learn.

A 192 x 192 eigendecomposition or a two-component mixture fit is far too small for
OpenBLAS's or OpenMP's thread teams: on an idle machine they gain nothing, on a loaded one
their spinning threads made these calls 10x slower than on one thread (measured: the noise
estimate's ``eigvalsh`` 3 ms idle, 31-42 ms at load 3). The package's own kernels take
their threads from ``et.set_num_threads``; these calls take one, whatever the environment.
"""

from __future__ import annotations

import threading

_controller = None
_lock = threading.Lock()


def single_threaded():
    """A context in which BLAS and OpenMP libraries loaded in this process use one thread
    (threadpoolctl; the libraries are found once, on first use)."""
    global _controller
    with _lock:
        if _controller is None:
            from threadpoolctl import ThreadpoolController

            _controller = ThreadpoolController()
    return _controller.limit(limits=1)
