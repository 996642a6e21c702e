"""eittrack-rs: track a moving target on a conductive surface from EIT voltage frames.

import eittrack_rs as et
mesh = et.disk_mesh(16, h0=0.212)
result = et.track_hmm(y, mesh)   # y: (T, n_meas) difference voltages
result.path, result.centers
"""

from ._core import DEFAULT_CONTACT_IMPEDANCE, EitError, SingularSystemError, __version__
from .io import calibrate, from_eidors_layout
from .model import ForwardModel, Mesh, Protocol, disk_mesh, jac_matrix, ring_disk_mesh
from .track import (
    KalmanFilter,
    LikelihoodEmission,
    MultiTrackResult,
    OnlineEstimate,
    OnlineMultiTracker,
    OnlineTracker,
    TrackResult,
    estimate_step,
    forward_backward,
    forward_filter,
    track_hmm,
    track_jac,
    track_kalman,
    track_multi,
    transition_matrix,
    viterbi,
)

__all__ = [
    "DEFAULT_CONTACT_IMPEDANCE",
    "EitError",
    "ForwardModel",
    "KalmanFilter",
    "LikelihoodEmission",
    "MultiTrackResult",
    "Mesh",
    "OnlineEstimate",
    "OnlineMultiTracker",
    "OnlineTracker",
    "Protocol",
    "SingularSystemError",
    "TrackResult",
    "__version__",
    "calibrate",
    "disk_mesh",
    "estimate_step",
    "forward_backward",
    "forward_filter",
    "from_eidors_layout",
    "jac_matrix",
    "ring_disk_mesh",
    "track_hmm",
    "track_jac",
    "track_kalman",
    "track_multi",
    "transition_matrix",
    "viterbi",
]
