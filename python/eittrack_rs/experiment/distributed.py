"""Running an experiment's tasks on Dask (``dask.distributed``), an optional dependency
(``pip install "eittrack-rs[dask]"``): nothing here is imported by an in-process run.

Faults: a task whose code raises is retried (``retries``); a task whose worker dies is
rescheduled by the scheduler on another worker (up to ``distributed.scheduler.allowed-failures``
times, 3 by default). Either costs that task, not the run.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager

from .config import Config

RETRIES = 2
#: Seconds to wait for an existing scheduler before giving up with an error.
CONNECT_TIMEOUT = 5
#: What Dask's nanny puts into a worker's environment and a local cluster of ours leaves out.
#: MALLOC_TRIM_THRESHOLD_ (65536 by default) fixes glibc's trim threshold, which stops its
#: mmap threshold from adapting: every temporary array larger than 128 KiB is then mapped
#: and unmapped, its pages faulted and zeroed each time. Measured: ``track_multi`` on one
#: sequence 1.39 s in a plain process, 1.93 s with that variable set, and the multi
#: experiment on two workers 3.1-3.6 s per sequence against 1.5-1.7 s in-process.
UNSET_WORKER_ENVIRON = ("MALLOC_TRIM_THRESHOLD_",)


def _dask():
    try:
        import dask.distributed as dd
    except ImportError as e:
        raise ImportError(
            "running on Dask needs dask.distributed: pip install 'eittrack-rs[dask]'"
        ) from e
    return dd


def submit_all(client, runner, cfg: Config, tasks: list, todo: list[int], suffix: str):
    """Yields ``(i, runner(task.fn, cfg, task.args))`` for each index of ``todo`` as its task
    finishes on the cluster. The keys end in ``suffix`` (the configuration's digest), so two
    runs sharing a cluster never mix results; unfinished tasks are cancelled if the caller
    stops early."""
    dd = _dask()
    futures = {
        client.submit(
            runner,
            tasks[i].fn,
            cfg,
            tasks[i].args,
            key=f"{tasks[i].key}-{suffix}",
            retries=RETRIES,
            pure=False,
        ): i
        for i in todo
    }
    try:
        for fut in dd.as_completed(futures):
            out = fut.result()
            fut.release()
            yield futures[fut], out
    finally:
        client.cancel([f for f in futures if not f.done()])


def warm(client, fn, cfg: Config, suffix: str) -> list:
    """Starts ``fn(cfg)`` once on every worker now, ahead of the tasks, so that the workers
    build their setups while the driver builds its own. Returns the futures: they must be
    held until the run ends (Dask forgets a task nobody holds)."""
    return [
        client.submit(
            fn, cfg, key=f"warm-{suffix}-{w}", workers=[w], allow_other_workers=False, pure=False
        )
        for w in client.scheduler_info()["workers"]
    ]


@contextmanager
def connect(scheduler: str | None = None, workers: int | None = None):
    """A Dask client: on the existing cluster at ``scheduler``, or on a local cluster of
    ``workers`` single-threaded worker processes started here and stopped on exit; ``None``
    (in-process) when neither is given."""
    if scheduler is None and workers is None:
        yield None
        return
    dd = _dask()
    if scheduler is not None:
        try:
            client = dd.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as e:
            raise OSError(f"scheduler: cannot reach {scheduler!r}: {e}") from None
        with client:
            yield client
        return
    # One thread per worker, Rust's pool included: the workers are the parallelism. The
    # nanny's environment is read when a worker spawns; a key removed before distributed was
    # imported would come back with its defaults (dask/distributed#8143), hence here.
    import dask

    environ = dask.config.get("distributed.nanny.pre-spawn-environ", default={})
    kept = {k: v for k, v in environ.items() if k not in UNSET_WORKER_ENVIRON}
    with (
        dask.config.set({"distributed.nanny.pre-spawn-environ": kept}),
        dd.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        ) as cluster,
        dd.Client(cluster) as client,
    ):
        pin_threads(client, 1)
        yield client


def pin_threads(client, n: int = 1) -> None:
    """Sets the Rust thread pool of every worker of ``client``'s cluster, present and
    future, to ``n`` threads (``experiment/dask_plugin.py`` says why an environment
    variable given to a ``LocalCluster`` does not do it)."""
    from .dask_plugin import PinThreads

    client.register_plugin(PinThreads(n))
