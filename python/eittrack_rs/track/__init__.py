"""The trackers and their parts: JAC, the Kalman filter, the HMM primitives, the paper's and
the likelihood emissions, and online tracking."""

from .hmm import forward_backward, forward_filter, transition_matrix, viterbi
from .hmm_tracker import track_hmm
from .jac import track_jac
from .kalman import KalmanFilter, track_kalman
from .likelihood import LikelihoodEmission, estimate_step
from .multi import MultiTrackResult, track_multi
from .multi_online import OnlineMultiTracker
from .online import OnlineEstimate, OnlineTracker
from .result import TrackResult

__all__ = [
    "KalmanFilter",
    "LikelihoodEmission",
    "MultiTrackResult",
    "OnlineMultiTracker",
    "OnlineEstimate",
    "OnlineTracker",
    "TrackResult",
    "estimate_step",
    "forward_backward",
    "forward_filter",
    "track_hmm",
    "track_jac",
    "track_kalman",
    "track_multi",
    "transition_matrix",
    "viterbi",
]
