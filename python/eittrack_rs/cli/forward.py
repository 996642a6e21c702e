"""``eittrack forward``: forward voltages of the paper's setup (a demo)."""

from __future__ import annotations

from .args import positive_float, positive_int


def add_forward_parser(sub) -> None:
    f = sub.add_parser("forward", help="print forward voltages for the paper's setup (a demo)")
    f.add_argument(
        "--h0",
        type=positive_float,
        default=0.15,
        help="distmesh element size (default %(default)g: ~290 elements)",
    )
    f.add_argument(
        "--electrodes",
        type=positive_int,
        default=16,
        help="number of electrodes (default %(default)s)",
    )


def cmd_forward(args) -> int:
    import numpy as np

    from ..model import ForwardModel, Protocol, disk_mesh

    mesh = disk_mesh(args.electrodes, h0=args.h0)
    fwd = ForwardModel(mesh, Protocol.opposite_adjacent(args.electrodes))
    v = fwd.solve(1.0)
    print(f"{mesh!r}; {fwd.protocol!r}")
    print("empty-surface voltages (first drive pattern), sigma = 1 S/m:")
    print(np.array2string(v[: len(fwd.protocol.meas_pairs[0])], precision=6))
    j = fwd.jacobian(1.0)
    print(f"Jacobian {j.shape}, |J|_max = {np.abs(j).max():.4g}")
    return 0
