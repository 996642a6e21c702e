"""An experiment's work as tasks: each a chunk of repetitions of one cell, run in-process or on
Dask by the same code.

A task is a module-level function of the (picklable) configuration and a few small arguments;
it draws every random number from (seed, repetition, stream) only, so its rows are the rows
the whole run would give, whatever the chunking, the worker or the order of completion.
Results are put back in the tasks' order. The in-process run goes through :func:`execute` as
well, so a run on a cluster is identical to it by construction (and tested).

Large shared inputs (meshes, dictionaries, gains: the :class:`Setup`) never travel with a task:
each worker process rebuilds them once from the configuration (:func:`worker_setup`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pickle
import shutil
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

from .config import Config
from .setup import Setup, build_setup

#: The configuration fields a :class:`Setup` depends on (its meshes, models and the state
#: mesh of the likelihood methods); runs that agree on them share a worker's setup.
SETUP_FIELDS = (
    "n_electrodes",
    "forward_h0",
    "inverse_h0",
    "mesh_seed",
    "background",
    "target",
    "state_h0",
)
_CACHE: OrderedDict = OrderedDict()
_MAX_CACHED = 2  # a worker serving two configurations in turn keeps both


def _cache_key(build: Callable, cfg, fields: tuple) -> tuple:
    return (build.__module__, build.__qualname__, *(getattr(cfg, f) for f in fields))


def _put(key: tuple, value) -> None:
    _CACHE[key] = value
    _CACHE.move_to_end(key)
    while len(_CACHE) > _MAX_CACHED:
        _CACHE.popitem(last=False)


def worker_cached(build: Callable, cfg, fields: tuple = SETUP_FIELDS) -> tuple:
    """``build(cfg)``, built once per process for the values of ``fields`` (a scenario's
    large shared inputs: each worker rebuilds them from the configuration rather than
    receiving them with every task); and the seconds spent building in this call (0 when
    cached)."""
    key = _cache_key(build, cfg, fields)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key], 0.0
    t0 = time.perf_counter()
    _put(key, build(cfg))
    return _CACHE[key], time.perf_counter() - t0


def worker_setup(cfg: Config) -> tuple[Setup, float]:
    """This process's :class:`Setup` for ``cfg`` (:func:`worker_cached`)."""
    return worker_cached(build_setup, cfg)


def share_setup(cfg: Config, setup: Setup) -> None:
    """Lets in-process tasks use the driver's setup instead of building their own."""
    _put(_cache_key(build_setup, cfg, SETUP_FIELDS), setup)


def config_json(cfg) -> dict:
    """A configuration (any dataclass) as JSON values: what a resume directory records and
    what a run's task keys are a digest of."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=repr))


#: Frames per task, by the cost of a frame: a paper-method pass costs about a microsecond per
#: frame, so 50,000 frames make tens of milliseconds against Dask's millisecond per task; the
#: likelihood methods cost ~100x more per frame, so fewer frames keep a task to a few seconds
#: (what a lost worker costs); the multi-target scenario's track_multi costs ~5 ms of one core
#: per frame (2.4 s per 500-frame sequence), several times the likelihood methods, so 500 frames
#: keep its tasks to a few seconds too. Measured figures: docs/scale-out.md.
FRAMES_PER_TASK = {"paper": 50_000, "likelihood": 1_000, "multi": 500}


def chunk_size(cfg: Config, rule: str, override: int | None = None) -> int:
    """Repetitions per task: ``override`` if given, else ``FRAMES_PER_TASK[rule]`` frames."""
    if override is not None:
        if override < 1:
            raise ValueError(f"chunk_size: expected at least 1, got {override}")
        return override
    return max(1, math.ceil(FRAMES_PER_TASK[rule] / cfg.frames))


def chunks(reps: int, size: int) -> list[tuple[int, int]]:
    """Repetition ranges [r0, r1) of at most ``size``, in order."""
    return [(r0, min(r0 + size, reps)) for r0 in range(0, reps, size)]


def digest(obj) -> str:
    """A short stable name for small JSON-able values (task keys, file names)."""
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=repr).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class Task:
    """``fn(cfg, *args)``: ``fn`` a module-level function (it pickles by reference) whose
    result is small (per-repetition numbers, not frames). ``key`` names the task stably
    across runs: the file its result is saved in, its key on the cluster."""

    key: str
    fn: Callable
    args: tuple = ()


def run_task(fn: Callable, cfg: Config, args: tuple) -> tuple:
    """Runs one task; returns its result and its seconds (of compute, where it ran)."""
    t0 = time.perf_counter()
    out = fn(cfg, *args)
    return out, time.perf_counter() - t0


@dataclass
class Stats:
    """What the task layer did in a run: tasks run and loaded from a resume directory, and
    the seconds tasks computed for (summed over workers) against the wall time they took."""

    tasks: int = 0
    resumed: int = 0
    busy_seconds: float = 0.0
    wall_seconds: float = 0.0
    workers: int = 0

    @classmethod
    def on(cls, client) -> Stats:
        """A run's stats on the cluster of ``client`` (None: in-process)."""
        return cls(workers=len(client.scheduler_info()["workers"]) if client is not None else 0)

    def describe(self) -> str:
        """One sentence for a summary."""
        where = f"on {self.workers} Dask workers" if self.workers else "in-process"
        return (
            f"Tasks: {self.tasks} {where} ({self.resumed} resumed), {self.busy_seconds:.3f} s "
            f"of compute summed over them, {self.wall_seconds:.3f} s wall."
        )


@dataclass
class Store:
    """A resume directory: one file per finished task, written by the driver as results come
    back (workers need no shared file system), each atomically (a temporary file renamed).
    ``config.json`` records the configuration and the scenario the tasks belong to; a
    directory written for another is refused rather than mixed in."""

    path: str
    cfg: Config
    scenario: str = "single"
    saved: int = 0
    loaded: int = 0
    _names: set = field(default_factory=set)

    def __post_init__(self):
        cells = os.path.join(self.path, "cells")
        os.makedirs(cells, exist_ok=True)
        meta = os.path.join(self.path, "config.json")
        want = {**config_json(self.cfg), "scenario": self.scenario}
        if os.path.exists(meta):
            with open(meta) as f:
                have = json.load(f)
            diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
            if diff:
                raise ValueError(
                    f"resume: {self.path!r} holds the tasks of another configuration "
                    f"(differs in {', '.join(diff)}); remove it or use the same options"
                )
        else:
            _atomic_write(meta, json.dumps(want, indent=2).encode())
        self._names = set(os.listdir(cells))

    def _file(self, task: Task) -> str:
        return os.path.join(self.path, "cells", task.key + ".pkl")

    def load(self, task: Task):
        if task.key + ".pkl" not in self._names:
            return None
        with open(self._file(task), "rb") as f:
            out = pickle.load(f)
        self.loaded += 1
        return out

    def save(self, task: Task, result) -> None:
        _atomic_write(self._file(task), pickle.dumps(result))
        self.saved += 1

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


def _atomic_write(path: str, data: bytes) -> None:
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def progress_bar(show: bool, desc: str):
    """A run's tqdm bar, counting finished tasks (:func:`execute` adds its tasks to it)."""
    from tqdm.auto import tqdm

    return tqdm(total=0, desc=desc, disable=not show, unit="task")


def execute(
    cfg: Config,
    tasks: list[Task],
    client=None,
    progress=None,
    store: Store | None = None,
    stats: Stats | None = None,
) -> list:
    """The tasks' results, in the tasks' order: those in ``store`` loaded, the others run
    in-process (``client`` None) or on the Dask cluster of ``client``, each saved to
    ``store`` as it finishes. ``progress`` (:func:`progress_bar`) grows by the tasks and
    advances by one per finished task."""
    if len({t.key for t in tasks}) != len(tasks):
        raise ValueError("tasks: keys must be unique")
    stats = stats if stats is not None else Stats()
    if progress is not None:
        progress.total += len(tasks)
        progress.refresh()
    t0 = time.perf_counter()
    results: list = [None] * len(tasks)
    todo = []
    for i, t in enumerate(tasks):
        saved = store.load(t) if store is not None else None
        if saved is None:
            todo.append(i)
        else:
            results[i] = saved[0]
            stats.resumed += 1
            if progress is not None:
                progress.update(1)
    if client is None:
        done = ((i, run_task(tasks[i].fn, cfg, tasks[i].args)) for i in todo)
    else:
        from .distributed import submit_all

        done = submit_all(client, run_task, cfg, tasks, todo, digest(config_json(cfg)))
    for i, out in done:
        if store is not None:
            store.save(tasks[i], out)
        results[i] = out[0]
        stats.busy_seconds += out[1]
        if progress is not None:
            progress.update(1)
    stats.tasks += len(tasks)
    stats.wall_seconds += time.perf_counter() - t0
    return results


def execute_groups(
    cfg: Config,
    groups: dict,
    client=None,
    progress=None,
    store: Store | None = None,
    stats: Stats | None = None,
) -> dict:
    """:func:`execute` on the tasks of every group at once (``{name: [Task, ...]}``); each
    group's results, in its tasks' order."""
    flat = [t for g in groups.values() for t in g]
    done = iter(execute(cfg, flat, client, progress, store, stats))
    return {name: [next(done) for _ in g] for name, g in groups.items()}
