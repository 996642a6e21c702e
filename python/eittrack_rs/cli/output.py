"""A command's output directory: all of its files appear together or none do, and an earlier
run is never replaced unless the user asks (``--force``)."""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from contextlib import contextmanager


def output_dir(path: str) -> str:
    """argparse type for ``--out``: a directory that does not exist yet, or exists, or could be
    created; nothing is created here (the command writes all at the end)."""
    parent = os.path.dirname(os.path.abspath(path))
    if os.path.exists(path) and not os.path.isdir(path):
        raise argparse.ArgumentTypeError(f"{path!r} exists and is not a directory")
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write to {path!r}: {parent!r} is not writable")
    return path


def check_replaceable(out: str, force: bool) -> None:
    """Refuses an existing non-empty ``out`` unless ``force``; called before any work."""
    if os.path.isdir(out) and os.listdir(out) and not force:
        raise FileExistsError(
            f"--out {out!r} exists and is not empty; choose another directory or give --force "
            "to replace it"
        )


def partial_dir(out: str) -> str:
    """Where a run keeps its finished tasks until its outputs are in place: beside ``out``,
    so that ``out`` itself only ever holds a complete set of outputs."""
    return os.path.abspath(out).rstrip(os.sep) + ".partial"


@contextmanager
def staged_output(out: str, force: bool):
    """Yields a fresh directory beside ``out`` to write into. On success it replaces ``out``
    whole (by renames, so a reader sees the old directory or the new one); on any error the
    staged files are removed and ``out`` is left as it was."""
    check_replaceable(out, force)
    out = os.path.abspath(out)
    parent, name = os.path.split(out)
    stage = tempfile.mkdtemp(prefix=f".{name}.", dir=parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(stage, 0o777 & ~umask)  # mkdtemp's 0700 would otherwise become the output's
    try:
        yield stage
        if os.path.isdir(out):
            # Again: the directory may have been filled while the command ran.
            check_replaceable(out, force)
            old = tempfile.mkdtemp(prefix=f".{name}.old.", dir=parent)
            os.rename(out, os.path.join(old, "previous"))
            os.rename(stage, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
