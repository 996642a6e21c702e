"""Helpers of ``test_no_crash.py``'s child interpreters: the check made on every call
(only ValueError/TypeError naming an argument, no NaN in or out), the hypothesis strategies
that turn valid arguments into wrong ones, and the small valid fixtures they start from."""

from __future__ import annotations

import numpy as np

HUGE = 10**12


def names_argument(e: BaseException, names: set[str]) -> bool:
    """The message leads with an argument's name, or pyo3's note names it; a singular
    system (valid arguments with no solution) names its cause instead."""
    from eittrack_rs import _core

    if isinstance(e, _core.SingularSystemError):
        return True
    msg = str(e)
    head = msg.split(":", 1)[0].strip()
    if head in names or head.startswith("argument '"):
        return True
    notes = " ".join(getattr(e, "__notes__", []))
    return any(f"'{n}'" in notes for n in names)


def has_nan(x) -> bool:
    if isinstance(x, np.ndarray):
        return x.dtype.kind in "fc" and bool(np.isnan(x).any())
    if isinstance(x, float):
        return x != x
    if isinstance(x, (tuple, list)):
        return any(has_nan(v) for v in x)
    if isinstance(x, dict):
        return any(has_nan(v) for v in x.values())
    return False


class Call:
    """Calls ``fn(**kwargs)`` and checks what comes out; ``nan_given`` marks a NaN input."""

    def __init__(self, names, aliases=()):
        self.names = set(names) | set(aliases)

    def __call__(self, fn, nan_given=False, **kwargs):
        try:
            out = fn(**kwargs)
        except (ValueError, TypeError) as e:
            assert names_argument(e, self.names), (
                f"{fn.__name__}: {type(e).__name__} names none of {sorted(self.names)}: {e!r}"
            )
            return None
        assert not nan_given, f"{fn.__name__}: a NaN input passed silently"
        assert not has_nan(out), f"{fn.__name__}: NaN in the result"
        return out


def strategies():
    from hypothesis import strategies as st

    float_kinds = ["valid"] * 10 + [
        "nan",
        "inf",
        "-inf",
        "int64",
        "float32",
        "complex",
        "object",
        "bool",
        "fortran",
        "strided",
        "rank+",
        "rank-",
        "empty",
        "short",
        "broadcast",
        "list",
        "none",
        "str",
    ]
    index_kinds = ["valid"] * 10 + [
        "negative",
        "range",
        "overflow",
        "float64",
        "int32",
        "uint64",
        "object",
        "bool",
        "fortran",
        "strided",
        "rank+",
        "rank-",
        "empty",
        "short",
        "broadcast",
        "list",
        "none",
    ]
    scalar_kinds = ["valid"] * 6 + [
        "nan",
        "inf",
        "-inf",
        "zero",
        "negative",
        "big",
        "tiny",
        "int",
        "bool",
        "complex",
        "str",
        "none",
        "array",
    ]
    count_kinds = ["valid"] * 6 + [
        "-1",
        "zero",
        "huge",
        "2**63",
        "10**30",
        "float",
        "bool",
        "none",
        "numpy",
        "str",
    ]

    def array_variant(x: np.ndarray, kind: str, rng: np.random.Generator):
        """x (float64 or int64) changed as `kind` says; (value, nan_given)."""
        flat = x.reshape(-1)
        if kind == "valid":
            return x, False
        if kind in ("nan", "inf", "-inf"):
            if x.size == 0:
                return x, False
            y = x.copy()
            y.flat[rng.integers(x.size)] = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf}[kind]
            return y, kind == "nan"
        if kind in ("negative", "range", "overflow"):
            if x.size == 0:
                return x, False
            y = x.copy()
            y.flat[rng.integers(x.size)] = {"negative": -1, "range": 10**9, "overflow": 2**62}[kind]
            return y, False
        if kind in ("int64", "float64", "int32", "uint64", "float32", "complex", "bool"):
            dt = {"complex": np.complex128, "bool": np.bool_}.get(kind, kind)
            return x.astype(dt), False
        if kind == "object":
            return x.astype(object), False
        if kind == "fortran":
            return np.asfortranarray(x), False
        if kind == "strided":
            return np.repeat(x, 2, axis=-1)[..., ::2] if x.ndim else x, False
        if kind == "rank+":
            return x[..., None], False
        if kind == "rank-":
            return flat if x.ndim > 1 else np.asarray(flat[0] if x.size else 0), False
        if kind == "empty":
            return x[:0], False
        if kind == "short":
            return x[..., :-1], False
        if kind == "broadcast":
            v = flat[0] if x.size else x.dtype.type(0)
            shape = (HUGE,) + x.shape[1:] if x.ndim > 1 else (HUGE,)
            return np.broadcast_to(v, shape), False
        if kind == "list":
            return x.tolist(), False
        if kind == "none":
            return None, False
        return "x", False

    def scalar_variant(v: float, kind: str):
        table = {
            "valid": v,
            "nan": float("nan"),
            "inf": float("inf"),
            "-inf": float("-inf"),
            "zero": 0.0,
            "negative": -abs(v) - 1.0,
            "big": 1e308,
            "tiny": 5e-324,
            "int": int(v) if v == v and abs(v) < 1e18 else 1,
            "bool": True,
            "complex": 1j,
            "str": "1.0",
            "none": None,
            "array": np.array([v, v]),
        }
        return table[kind], kind == "nan"

    def count_variant(v: int, kind: str):
        table = {
            "valid": v,
            "-1": -1,
            "zero": 0,
            "huge": HUGE,
            "2**63": 2**63,
            "10**30": 10**30,
            "float": float(v),
            "bool": True,
            "none": None,
            "numpy": np.int64(v),
            "str": "3",
        }
        return table[kind]

    @st.composite
    def arrays(draw, x, index=False):
        kind = draw(st.sampled_from(index_kinds if index else float_kinds))
        seed = draw(st.integers(0, 2**32 - 1))
        return array_variant(np.asarray(x), kind, np.random.default_rng(seed))

    @st.composite
    def scalars(draw, v):
        return scalar_variant(v, draw(st.sampled_from(scalar_kinds)))

    @st.composite
    def counts(draw, v):
        return count_variant(v, draw(st.sampled_from(count_kinds)))

    return arrays, scalars, counts


def given_examples(*strategies, n=40):
    from hypothesis import HealthCheck, given, settings

    return lambda f: settings(
        derandomize=True,
        max_examples=n,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )(given(*strategies)(f))


def fixtures():
    from eittrack_rs import _core

    mesh = _core.ring_disk(2, 8)
    prot = _core.Protocol.pyeit_std(8, 4, 1)
    fm = _core.ForwardModel(mesh, prot)
    tr = _core.Transition.neighbour(mesh)
    m = tr.n_states
    return _core, mesh, prot, fm, tr, m
