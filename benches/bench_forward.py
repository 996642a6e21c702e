"""Forward-model benchmark: eittrack_rs against pyEIT and scikit-fem + SuperLU, one run.

Four comparisons, each on identical meshes, conductivities and protocol (pyEIT's
``create(16, dist_exc=8, step_meas=1, parser_meas="std")`` = ``Protocol.opposite_adjacent``):

1. ``EITForward.solve_eit`` vs ``ForwardModel.solve`` on pyEIT distmesh disks.
2. ``EITForward.compute_jac`` vs ``ForwardModel.jacobian`` at about 5,800 elements
   (pyEIT's J is -dv/dsigma: compared against ``-compute_jac``).
3. scikit-fem (P1 Laplacian with a P0 conductivity) + grounding one node + scipy's
   ``splu`` + 16 drive-pattern solves vs ``ForwardModel.solve`` on ``ring_disk_mesh(104)``
   (64,896 elements), both on our nodes and elements.
4. Ours alone: ``jacobian`` at 99,846 elements, ``dictionary`` at 293 elements.

"solve" times are per call with the model already built (ours: numeric assembly, numeric
Cholesky, the unit-current solves and the voltages; the symbolic factorisation belongs to
construction, timed separately as "setup"). Each time is the median of ``--repeat`` calls
after one warm-up call. Every pair is checked to agree numerically (max relative difference,
relative to the largest reference value).

BLAS is pinned to 1 thread by default (``--blas-threads 0``: OpenBLAS's default), which is
the references' best setting here: SuperLU's 16 triangular solves took 49 ms with 1 thread
and 470 ms with 2 oversubscribed OpenBLAS threads on this 2-core machine under load; pyEIT's
times do not change. Ours does not use BLAS.

    /tmp/venv/bin/python benches/bench_forward.py
"""

from __future__ import annotations

import argparse
import os
import time
from functools import partial

import numpy as np

import eittrack_rs as et

PYEIT_H0 = (0.212, 0.15, 0.1, 0.06, 0.035)


def timed(fn, repeat, warmup=1):
    """(median seconds, fastest seconds, last result) over ``repeat`` calls after
    ``warmup`` untimed calls."""
    out = None
    for _ in range(warmup):
        out = fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times)), out


def smooth_sigma(centroids):
    """A non-constant conductivity in (0.5, 1.5), the same for every solver."""
    c = np.asarray(centroids)
    return 1.0 + 0.5 * np.sin(3.0 * c[:, 0]) * np.cos(2.0 * c[:, 1])


def rel_diff(a, ref):
    return float(np.max(np.abs(a - ref)) / np.max(np.abs(ref)))


def pyeit_mesh(h0, seed=0):
    import pyeit.mesh as pm

    np.random.seed(seed)  # noqa: NPY002 (distmesh draws from numpy's global state)
    return pm.create(16, h0=h0)


def pyeit_protocol():
    from pyeit.eit import protocol

    return protocol.create(16, dist_exc=8, step_meas=1, parser_meas="std")


def fmt_t(s):
    if s < 1e-3:
        return f"{s * 1e6:.0f} us"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def fmt_pair(med, best):
    return f"{fmt_t(med)} ({fmt_t(best)})"


def bench_pyeit_solve(h0s, repeat):
    from pyeit.eit.fem import EITForward

    proto = pyeit_protocol()
    rows = []
    for h0 in h0s:
        pm = pyeit_mesh(h0)
        sigma = smooth_sigma(pm.elem_centers[:, :2])
        t0 = time.perf_counter()
        fwd_p = EITForward(pm, proto)
        setup_p = time.perf_counter() - t0
        t0 = time.perf_counter()
        fwd_o = et.ForwardModel(et.Mesh.from_pyeit(pm))
        setup_o = time.perf_counter() - t0
        tp = timed(partial(fwd_p.solve_eit, sigma), repeat)
        to = timed(partial(fwd_o.solve, sigma), max(4 * repeat, 20))
        rows.append((h0, pm.n_elems, setup_p, setup_o, tp, to, rel_diff(to[2], tp[2])))
    return rows


def bench_pyeit_jac(h0, repeat):
    from pyeit.eit.fem import EITForward

    pm = pyeit_mesh(h0)
    sigma = smooth_sigma(pm.elem_centers[:, :2])
    fwd_p = EITForward(pm, pyeit_protocol())
    fwd_o = et.ForwardModel(et.Mesh.from_pyeit(pm))
    tp = timed(lambda: fwd_p.compute_jac(sigma)[0], repeat, warmup=0)
    to = timed(lambda: fwd_o.jacobian(sigma), max(4 * repeat, 10))
    return pm.n_elems, tp, to, rel_diff(to[2], -tp[2])


def skfem_pipeline(mesh, sigma, proto, ground):
    """scikit-fem + SuperLU, the way a scikit-fem user would write it.

    Returns ``(setup, stages)``: ``setup()`` builds the mesh and bases (conductivity-free);
    ``stages(state)`` returns the three timed stages as functions: assemble K(sigma) and
    ground ``ground`` (drop its row and column); factorise with ``splu``; solve the 16
    drive patterns and read the 192 voltages.
    """
    import scipy.sparse.linalg as spla
    from skfem import Basis, BilinearForm, ElementTriP0, ElementTriP1, MeshTri, asm
    from skfem.helpers import dot, grad

    nodes, elements = np.asarray(mesh.nodes), np.asarray(mesh.elements)
    el_pos = np.array([e[0] for e in mesh.electrodes])
    ex, meas = proto.ex_mat, proto.meas_mat
    n = nodes.shape[0]
    keep = np.setdiff1d(np.arange(n), [ground])

    @BilinearForm
    def laplace(u, v, w):
        return w["sigma"] * dot(grad(u), grad(v))

    def setup():
        m = MeshTri(nodes.T.copy(), elements.T.copy())
        basis = Basis(m, ElementTriP1())
        return basis, basis.with_element(ElementTriP0())

    def assemble(state):
        basis, basis0 = state
        K = asm(laplace, basis, sigma=basis0.interpolate(sigma)).tocsr()
        return K[keep][:, keep].tocsc()

    def factorise(a):
        return spla.splu(a)

    def solve(lu):
        B = np.zeros((n, len(ex)))
        B[el_pos[ex[:, 0]], np.arange(len(ex))] = 1.0
        B[el_pos[ex[:, 1]], np.arange(len(ex))] = -1.0
        U = np.zeros((n, len(ex)))
        U[keep] = lu.solve(B[keep])
        ue = U[el_pos]  # (16 electrodes, 16 patterns)
        k = np.arange(len(ex))[:, None]
        return (ue[meas[:, :, 0], k] - ue[meas[:, :, 1], k]).reshape(-1)

    return setup, assemble, factorise, solve


def bench_skfem(n_rings, repeat):
    mesh = et.ring_disk_mesh(n_rings, 16)
    sigma = smooth_sigma(mesh.centroids)
    el = {e[0] for e in mesh.electrodes}
    ground = next(i for i in range(mesh.n_nodes) if i not in el)
    setup, assemble, factorise, solve = skfem_pipeline(mesh, sigma, pyeit_protocol(), ground)
    t_setup_s = timed(setup, 3, warmup=0)
    state = t_setup_s[2]
    whole = timed(lambda: solve(factorise(assemble(state))), repeat)
    # stage breakdown, each stage timed alone
    t_asm = timed(lambda: assemble(state), repeat)
    t_lu = timed(lambda: factorise(t_asm[2]), repeat)
    t_sol = timed(lambda: solve(t_lu[2]), repeat)
    t0 = time.perf_counter()
    fwd = et.ForwardModel(mesh)
    t_setup_o = time.perf_counter() - t0
    ours = timed(lambda: fwd.solve(sigma), max(4 * repeat, 10))
    stages = (t_asm[0], t_lu[0], t_sol[0])
    err = rel_diff(ours[2], whole[2])
    return mesh.n_elements, t_setup_s[0], t_setup_o, whole, stages, ours, err


def bench_ours(big_rings, dict_h0, repeat):
    mesh = et.ring_disk_mesh(big_rings, 16)
    fwd = et.ForwardModel(mesh)
    sigma = smooth_sigma(mesh.centroids)
    t_jac = timed(lambda: fwd.jacobian(sigma), repeat)
    small = et.disk_mesh(16, h0=dict_h0)
    fwd_s = et.ForwardModel(small)
    t_dict = timed(lambda: fwd_s.dictionary(1.0, 1000.0), max(4 * repeat, 20))
    # spot check: dictionary rows equal solve with the single element changed
    errs = []
    for k in (0, small.n_elements // 2, small.n_elements - 1):
        s = np.ones(small.n_elements)
        s[k] = 1000.0
        errs.append(rel_diff(t_dict[2][k], fwd_s.solve(s)))
    return mesh.n_elements, t_jac, small.n_elements, t_dict, max(errs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--h0", type=float, nargs="+", default=list(PYEIT_H0))
    ap.add_argument("--jac-h0", type=float, default=0.035, help="0.035: 5,798 elements")
    ap.add_argument("--skfem-rings", type=int, default=104, help="104: 64,896 elements")
    ap.add_argument("--big-rings", type=int, default=129, help="129: 99,846 elements")
    ap.add_argument("--dict-h0", type=float, default=0.15, help="0.15: 293 elements")
    ap.add_argument("--repeat", type=int, default=5, help="timed calls per measurement")
    ap.add_argument("--blas-threads", type=int, default=1, help="0: BLAS default")
    ap.add_argument("--sections", default="1234", help="which comparisons to run, e.g. 3")
    a = ap.parse_args(argv)
    if a.blas_threads > 0:
        from threadpoolctl import threadpool_limits

        threadpool_limits(a.blas_threads)

    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    blas = a.blas_threads or "default"
    print(f"eittrack_rs {et.__version__}; BLAS threads {blas}; load average {load}")
    print("times: median of the timed calls (fastest in parentheses)")
    if "1" in a.sections:
        section_pyeit_solve(a)
    if "2" in a.sections:
        section_pyeit_jac(a)
    if "3" in a.sections:
        section_skfem(a)
    if "4" in a.sections:
        section_ours(a)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"\nload average after: {load}")


def section_pyeit_solve(a):
    print("\n1. solve: pyEIT EITForward.solve_eit vs ForwardModel.solve (pyEIT meshes)")
    print(
        f"{'h0':>6} {'elems':>6} {'setup pyEIT':>12} {'setup ours':>11} "
        f"{'pyEIT':>20} {'ours':>20} {'ratio':>7} {'max rel diff':>13}"
    )
    for h0, e, sp_, so, tp, to, err in bench_pyeit_solve(a.h0, a.repeat):
        print(
            f"{h0:6.3f} {e:6d} {fmt_t(sp_):>12} {fmt_t(so):>11} {fmt_pair(*tp[:2]):>20} "
            f"{fmt_pair(*to[:2]):>20} {tp[0] / to[0]:6.0f}x {err:13.2e}"
        )


def section_pyeit_jac(a):
    print("\n2. Jacobian: pyEIT compute_jac vs ForwardModel.jacobian (vs -compute_jac)")
    e, tp, to, err = bench_pyeit_jac(a.jac_h0, max(1, a.repeat // 2))
    print(
        f"h0 {a.jac_h0}, {e} elements: pyEIT {fmt_pair(*tp[:2])}, ours {fmt_pair(*to[:2])}, "
        f"ratio {tp[0] / to[0]:.0f}x, max rel diff {err:.2e}"
    )


def section_skfem(a):
    print("\n3. solve: scikit-fem + SuperLU vs ForwardModel.solve (same ring_disk mesh)")
    e, ss, so, whole, (ta, tl, tsol), ours, err = bench_skfem(a.skfem_rings, a.repeat)
    print(
        f"{e} elements; setup (mesh + bases / pattern + symbolic): skfem {fmt_t(ss)}, "
        f"ours {fmt_t(so)}\n"
        f"  assembly + factorisation + 16 patterns: skfem+splu {fmt_pair(*whole[:2])} "
        f"[assembly {fmt_t(ta)}, splu {fmt_t(tl)}, solves {fmt_t(tsol)}], "
        f"ours {fmt_pair(*ours[:2])}\n"
        f"  ratio {whole[0] / ours[0]:.1f}x (setup + solve: "
        f"{(ss + whole[0]) / (so + ours[0]):.1f}x); max rel diff {err:.2e}"
    )


def section_ours(a):
    print("\n4. ours alone")
    e, tj, es, td, err = bench_ours(a.big_rings, a.dict_h0, a.repeat)
    print(f"jacobian, {e} elements (192 x {e}): {fmt_pair(*tj[:2])}")
    print(f"dictionary, {es} elements: {fmt_pair(*td[:2])} (rows vs solve: max rel diff {err:.2e})")


if __name__ == "__main__":
    main()
