"""Minimisers of a function of one variable on an interval, to a tolerance (the step
search of ``track/auto.py``): Brent's bounded search with its ends checked, and a bracketing
search from a good start."""

from __future__ import annotations

from scipy import optimize


def bounded_search(f, bounds: tuple[float, float], tol: float) -> float:
    """Brent's bounded search for the minimum of ``f`` on ``bounds`` (absolute tolerance
    ``tol``), with the ends checked where it converged next to one: the bounded search
    never evaluates them, and an optimum at a bound must be found as such."""
    res = optimize.minimize_scalar(f, bounds=bounds, method="bounded", options={"xatol": tol})
    ends = [e for e in bounds if abs(float(res.x) - e) < 3 * tol]
    return min([float(res.x), *ends], key=f)


#: The growth of the walk's strides while the search has not yet bracketed the optimum.
GROWTH = 1.618


def bracket_search(f, start: float, bounds: tuple[float, float], tol: float):
    """The minimum of a unimodal ``f`` on ``bounds`` = (a, b) to within ``tol``: ``start``
    and its neighbours ``tol`` away (the lower one first); while a neighbour is better, a
    walk that way with strides growing by :data:`GROWTH`, until a probe is worse or at a
    bound; then probes inside the bracket (the vertex of the parabola through the best
    point and its neighbours, or ``tol`` into the larger side) until both sides are at most
    ``tol``: the minimum then lies within ``tol`` of the best point, which is returned with
    its value and the number of evaluations. A start better than both its neighbours
    costs three evaluations."""
    a, b = bounds
    vals: dict[float, float] = {}

    def probe(x: float) -> float:
        x = float(min(max(x, a), b))
        if x not in vals:
            vals[x] = f(x)
        return x

    x = probe(start)
    for direction in (-1.0, 1.0):
        stride = tol
        while x != (a if direction < 0 else b):
            nxt = probe(x + direction * stride)
            if vals[nxt] >= vals[x]:
                break
            x, stride = nxt, stride * GROWTH
        if x != start:
            break
    while True:
        xs = sorted(vals)
        k = xs.index(x)
        left = xs[k - 1] if k > 0 else None
        right = xs[k + 1] if k + 1 < len(xs) else None
        sl = x - left if left is not None else 0.0
        sr = right - x if right is not None else 0.0
        # The slack: a probe placed ``tol`` from the best must close its side.
        if max(sl, sr) <= tol * (1 + 1e-9):
            return x, vals[x], len(vals)
        v = vertex(left, x, right, vals) if left is not None and right is not None else None
        # The vertex when it is a new place inside the bracket, else ``tol`` into the
        # larger side.
        if v is None or not (left + tol / 3 < v < right - tol / 3 and abs(v - x) > tol / 3):
            v = x - tol if sl >= sr else x + tol
        v = probe(v)
        if vals[v] < vals[x]:
            x = v


def vertex(x0: float, x1: float, x2: float, vals: dict) -> float | None:
    """The vertex of the parabola through three probes (None when they are collinear)."""
    f0, f1, f2 = vals[x0], vals[x1], vals[x2]
    den = (x1 - x0) * (f1 - f2) - (x1 - x2) * (f1 - f0)
    if den == 0:
        return None
    num = (x1 - x0) ** 2 * (f1 - f2) - (x1 - x2) ** 2 * (f1 - f0)
    return x1 - 0.5 * num / den
