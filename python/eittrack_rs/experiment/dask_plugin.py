"""A Dask worker plugin that sets each worker's Rust thread pool (imported only with Dask).

``LocalCluster(env={"EITTRACK_NUM_THREADS": "1"})`` is not enough: the nanny sets that
variable inside the worker process after it starts, and a worker whose start imports
eittrack-rs first (a spawned worker re-imports the parent's ``__main__``: a script or the
``eittrack`` command) has already read the environment, and keeps the default of every
core. Measured: two such workers on 2 cores ran four compute threads, and each task took
50% longer than on one worker alone. The plugin sets the pool on every worker, present and
future, whatever was imported first.
"""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin


class PinThreads(WorkerPlugin):
    """``et.set_num_threads(n)`` on each worker."""

    name = "eittrack-threads"

    def __init__(self, n: int = 1):
        self.n = int(n)

    def setup(self, worker):
        from .. import _core

        _core.set_num_threads(self.n)
