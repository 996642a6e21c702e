"""Frames and a reference frame from files, in the order of ``Protocol.adjacent(16)``.

Formats, chosen by the file's extension:

- ``.mat`` (``scipy.io.loadmat``) and ``.npz`` (``numpy.load``): named variables; the frames
  and the reference are two variables of the same file.
- ``.npy`` and ``.csv``: the file is one array, one frame per row; the reference frame is
  another such file holding one row.

Widths: a frame of 256 values is in the EIDORS adjacent layout (slot ``16 i + j``:
stimulation ``i``, measurement ``j``) and is mapped by :func:`from_eidors_layout`; a frame of
208 values is taken as already in the protocol's order and passed through unchanged. A
variable of a ``.mat`` / ``.npz`` file may also be stored slots by frames, ``(256, T)`` or
``(208, T)``, as EIDORS stores it: an axis of 256 is the slots axis if there is one (the
first axis if both are), else an axis of 208 (the first if both are); rows of a ``.npy`` /
``.csv`` file are always frames.

CSV: comma-separated real numbers, one frame per line; blank lines and lines starting with
``#`` are skipped; no header line. Every failure is a one-line ``ValueError`` naming the
option (``--frames``, ``--reference`` or ``FILE``), the file or variable and what was wrong.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .eidors import eidors_adjacent_slots, from_eidors_layout

N_ELECTRODES = 16
N_SLOTS = N_ELECTRODES * N_ELECTRODES
N_MEAS = N_ELECTRODES * (N_ELECTRODES - 3)
VARIABLE_FILES = (".mat", ".npz")
ROW_FILES = (".npy", ".csv")
WIDTHS = f"{N_SLOTS} (EIDORS adjacent layout) or {N_MEAS} (already in protocol order)"

__all__ = [
    "ROW_FILES",
    "VARIABLE_FILES",
    "Reference",
    "file_kind",
    "parse_csv_line",
    "read_frames",
    "read_reference",
    "read_rows",
]


def file_kind(path: str, option: str) -> str:
    """The file's extension (lower case), checked to be a readable file of a known format."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in VARIABLE_FILES + ROW_FILES:
        raise ValueError(
            f"{option}: {path!r} has extension {ext or 'none'!r}; expected one of "
            f"{', '.join(VARIABLE_FILES + ROW_FILES)}"
        )
    if os.path.isdir(path):
        raise ValueError(f"{option}: {path!r} is a directory, not a {ext} file")
    if not os.path.exists(path):
        raise ValueError(f"{option}: {path!r} does not exist")
    return ext


def parse_csv_line(line: str, where: str) -> np.ndarray | None:
    """One CSV line as a float64 row; None for a blank or ``#`` comment line. ``where`` names
    the line in the error (e.g. ``"FILE 'x.csv' line 3"``). ``nan`` parses: the EIDORS
    layout's unused slots may hold it; :func:`to_protocol` refuses it in a kept channel."""
    text = line.strip()
    if not text or text.startswith("#"):
        return None
    fields = text.split(",")
    try:
        row = np.array(fields, dtype=np.float64)
    except ValueError:
        col = next(k for k, f in enumerate(fields) if not _is_number(f))
        raise ValueError(
            f"{where}: column {col + 1} is {fields[col].strip()!r}, not a number"
        ) from None
    return row  # finite values are checked where the kept channels are known


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _read_csv(path: str, option: str) -> np.ndarray:
    rows, width = [], None
    with open(path, encoding="utf-8-sig", errors="replace") as fh:  # -sig: spreadsheets' BOM
        for n, line in enumerate(fh, start=1):
            where = f"{option}: {path!r} line {n}"
            row = parse_csv_line(line, where)
            if row is None:
                continue
            if width is None:
                width = row.size
            elif row.size != width:
                raise ValueError(
                    f"{where}: {row.size} values; the first frame has {width} (one frame "
                    "per line, all of the same width)"
                )
            rows.append(row)
    if not rows:
        raise ValueError(f"{option}: {path!r} holds no frames (empty, or only comments)")
    return np.vstack(rows)


def _load_variables(path: str, ext: str, option: str):
    if ext == ".npz":
        try:
            return np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise ValueError(f"{option}: cannot read {path!r} as a .npz file: {e}") from None
    import scipy.io

    try:
        return scipy.io.loadmat(path)
    except NotImplementedError as e:  # MATLAB v7.3 (HDF5) files
        raise ValueError(f"{option}: cannot read {path!r}: {e}") from None
    except (scipy.io.matlab.MatReadError, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{option}: cannot read {path!r} as a MATLAB .mat file: {e}") from None


def _load_rows(path: str, ext: str, option: str) -> np.ndarray:
    if ext == ".csv":
        return _read_csv(path, option)
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{option}: cannot read {path!r} as a .npy file: {e}") from None


def _variable(data, name: str, option: str, path: str) -> np.ndarray:
    if name not in data:
        names = sorted(k for k in data if not k.startswith("__"))
        raise ValueError(
            f"{option}: no variable {name!r} in {path}; it has {', '.join(names) or 'none'}"
        )
    return np.asarray(data[name])


def to_protocol(x: np.ndarray, what: str, *, rows_are_frames: bool) -> np.ndarray:
    """Frames ``(T, 208)`` in protocol order from an array of 256- or 208-value frames."""
    if x.dtype.kind not in "iufc":
        raise ValueError(
            f"{what} is not a numeric array (read as dtype {x.dtype}, shape {x.shape})"
        )
    if x.ndim == 1:
        x = x[None, :]
    elif x.ndim == 2 and not rows_are_frames:
        for width in (N_SLOTS, N_MEAS):  # a 256-long axis wins, then the first axis
            if width in x.shape:
                x = x.T if x.shape[0] == width else x  # slots by frames, as EIDORS stores it
                break
    if x.ndim != 2 or x.shape[1] not in (N_SLOTS, N_MEAS):
        layout = "one frame per row, (T, W)" if rows_are_frames else "(W, T) or (T, W)"
        raise ValueError(
            f"{what} has shape {x.shape}; expected {layout} with W = {WIDTHS} values per frame"
        )
    if x.shape[0] == 0:
        raise ValueError(f"{what} has shape {x.shape}: no frames")
    if x.shape[1] == N_MEAS:
        out = np.ascontiguousarray(x if x.dtype.kind in "fc" else x.astype(np.float64))
        bad = ~np.isfinite(out)
        if bad.any():
            t, k = np.unravel_index(int(np.argmax(bad)), out.shape)
            raise ValueError(f"{what}: frame {int(t)}, channel {int(k)} is not finite")
        return out
    try:
        return from_eidors_layout(x.T, n_electrodes=N_ELECTRODES)  # (256, T): slots by frames
    except (ValueError, TypeError) as e:
        msg = str(e)
        raise ValueError(f"{what}: {msg[3:] if msg.startswith('x: ') else msg}") from None


def channel_slot(k: int, width: int) -> str:
    """Where protocol channel ``k`` sits in a file of ``width``-value frames, for messages."""
    if width != N_SLOTS:
        return f"column {k}"
    slot = int(eidors_adjacent_slots(N_ELECTRODES)[k])
    stim, meas = divmod(slot, N_ELECTRODES)
    return f"file slot {slot}: stimulation {stim}, measurement {meas}"


def _row_file(path: str, option: str, holding: str) -> np.ndarray:
    """The rows of a ``.npy`` / ``.csv`` file; another kind is refused, saying that here the
    argument is a file ``holding`` something one per row."""
    ext = file_kind(path, option)
    if ext not in ROW_FILES:
        raise ValueError(f"{option}: {path!r} is a {ext} file; {holding} ({', '.join(ROW_FILES)})")
    return _load_rows(path, ext, option)


def read_rows(path: str, option: str) -> np.ndarray:
    """Frames (T, 208) in protocol order from a ``.npy`` / ``.csv`` file of one frame per
    row (``option`` names the argument in errors)."""
    x = _row_file(path, option, "expected frames one per row")
    return to_protocol(x, f"{option}: file {path!r}", rows_are_frames=True)


def read_reference(path: str, option: str = "--reference") -> Reference:
    """The reference frame of a ``.npy`` / ``.csv`` file holding one row."""
    x = _row_file(path, option, "here the reference is a file holding one frame as one row")
    return _one_frame(x, f"{option}: file {path!r}", rows_are_frames=True)


@dataclass
class Reference:
    """The reference frame ``(208,)`` in protocol order; ``what`` names it in messages and
    ``width`` is its width in the file (256 or 208), to say where a bad channel sits."""

    frame: np.ndarray
    what: str
    width: int

    def check_divisible(self, part: str) -> None:
        """A channel that is zero (or too small to divide by) names its place in the file;
        the tolerance is ``calibrate``'s."""
        rr = np.real(self.frame) if part == "real" else np.abs(self.frame)
        tol = 1e-12 * float(np.median(np.abs(rr)))
        bad = np.flatnonzero(np.abs(rr) <= tol)
        if bad.size:
            k = int(bad[0])
            raise ValueError(
                f"{self.what} is zero at channel {k} ({channel_slot(k, self.width)}; value "
                f"{float(rr[k])!r} with --part {part}); {bad.size} such channel(s); cannot "
                "normalise by it"
            )


def _one_frame(x: np.ndarray, what: str, *, rows_are_frames: bool) -> Reference:
    width = x.shape[-1] if rows_are_frames or x.ndim < 2 else _stored_width(x)
    ref = to_protocol(x, what, rows_are_frames=rows_are_frames)
    if ref.shape[0] != 1:
        raise ValueError(
            f"{what} holds {ref.shape[0]} frames; expected one reference frame ({WIDTHS} values)"
        )
    return Reference(ref[0], what, width)


def _stored_width(x: np.ndarray) -> int:
    return x.shape[0] if x.shape[0] in (N_SLOTS, N_MEAS) else x.shape[-1]


def read_frames(
    path: str, frames: str | None = None, reference: str | None = None
) -> tuple[np.ndarray, Reference]:
    """``(frames (T, 208) in protocol order, the reference frame)``.

    ``.mat`` / ``.npz``: ``frames`` and ``reference`` name variables of ``path``. ``.npy`` /
    ``.csv``: ``path`` holds the frames, ``frames`` must be None, and ``reference`` names a
    ``.npy`` / ``.csv`` file holding the reference frame as one row.
    """
    ext = file_kind(path, "FILE")
    if reference is None:
        raise ValueError(
            "--reference: required: "
            + ("a variable of FILE" if ext in VARIABLE_FILES else "a file of one frame")
        )
    if ext in ROW_FILES:
        if frames is not None:
            raise ValueError(
                f"--frames: {path!r} is a {ext} file holding the frames itself (one per row); "
                "--frames names a variable of a .mat or .npz file"
            )
        return read_rows(path, "FILE"), read_reference(reference)
    data = _load_variables(path, ext, "FILE")
    if frames is None:
        names = sorted(k for k in data if not k.startswith("__"))
        raise ValueError(
            f"--frames: required for a {ext} file: the variable holding the frames "
            f"({path} has {', '.join(names) or 'none'})"
        )
    fx = _variable(data, frames, "--frames", path)
    rx = _variable(data, reference, "--reference", path)
    y = to_protocol(fx, f"--frames: variable {frames!r}", rows_are_frames=False)
    return y, _one_frame(rx, f"--reference: variable {reference!r}", rows_are_frames=False)
