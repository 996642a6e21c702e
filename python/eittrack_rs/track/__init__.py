"""The trackers and their parts: JAC, the Kalman filter, the HMM primitives, the paper's and
the likelihood emissions, and online tracking."""

from .auto import AutoTracker, auto_state_mesh, estimate_step_ml, track
from .hmm import forward_backward, forward_filter, transition_matrix, viterbi
from .hmm_tracker import track_hmm
from .jac import track_jac
from .kalman import KalmanFilter, track_kalman
from .likelihood import LikelihoodEmission, estimate_step
from .online import OnlineEstimate, OnlineTracker
from .result import TrackResult

__all__ = [
    "AutoTracker",
    "KalmanFilter",
    "LikelihoodEmission",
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
    "transition_matrix",
    "viterbi",
]
