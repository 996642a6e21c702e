"""Assertion helpers shared by the test modules."""

import numpy as np
import pytest


def rel(a, b) -> float:
    """max |a - b| / max |b|: the relative error the tests' tolerances refer to."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / np.abs(b).max())


def raises_named(exc, name: str, fn, *args, **kwargs):
    """Asserts ``fn(*args)`` raises ``exc`` whose message starts with ``"name:"``."""
    with pytest.raises(exc) as info:
        fn(*args, **kwargs)
    msg = str(info.value)
    assert msg.startswith(f"{name}:"), f"message does not lead with {name!r}: {msg!r}"
    return msg
