"""The trackers and their parts: JAC, the Kalman filter, the HMM primitives, the paper's and
the likelihood emissions, and online tracking.

The package is also callable: ``et.track(y, mesh, ...)`` is :func:`eittrack_rs.track.auto.track`
(the recommended tracker), while ``eittrack_rs.track.hmm`` and the other submodules stay
importable under their names.
"""

import inspect as _inspect
import sys as _sys
import types as _types

from .auto import AutoTracker, auto_state_mesh, track
from .hmm import forward_backward, forward_filter, transition_matrix, viterbi
from .hmm_tracker import track_hmm
from .jac import track_jac
from .kalman import KalmanFilter, track_kalman
from .likelihood import LikelihoodEmission, estimate_step
from .motion import estimate_step_ml
from .multi import MultiTrackResult, track_multi
from .multi_online import OnlineMultiTracker
from .online import OnlineEstimate, OnlineTracker
from .result import TrackResult

__all__ = [
    "AutoTracker",
    "KalmanFilter",
    "LikelihoodEmission",
    "MultiTrackResult",
    "OnlineMultiTracker",
    "OnlineEstimate",
    "OnlineTracker",
    "TrackResult",
    "auto_state_mesh",
    "estimate_step",
    "estimate_step_ml",
    "forward_backward",
    "forward_filter",
    "track",
    "track_hmm",
    "track_jac",
    "track_kalman",
    "track_multi",
    "transition_matrix",
    "viterbi",
]


class _CallableModule(_types.ModuleType):
    """The ``eittrack_rs.track`` package, callable as ``track(y, mesh, ...)``: one name is
    both the subpackage and the recommended tracker, so that neither breaks."""

    def __call__(self, *args, **kwargs):
        return track(*args, **kwargs)


_sys.modules[__name__].__class__ = _CallableModule
__signature__ = _inspect.signature(track)
