"""eittrack-rs: track a moving target on a conductive surface from EIT voltage frames.

import eittrack_rs as et
mesh = et.disk_mesh(16, h0=0.212)
result = et.track_hmm(y, mesh)   # y: (T, n_meas) difference voltages
result.path, result.centers
"""

from ._core import DEFAULT_CONTACT_IMPEDANCE, EitError, SingularSystemError, __version__
from ._forward import ForwardModel
from ._mesh import Mesh, disk_mesh, ring_disk_mesh
from ._protocol import Protocol
from .hmm import forward_backward, forward_filter, transition_matrix, viterbi
from .hmm_tracker import track_hmm
from .likelihood import LikelihoodEmission, estimate_step
from .online import OnlineEstimate, OnlineTracker
from .realdata import calibrate, from_eidors_layout
from .trackers import KalmanFilter, TrackResult, jac_matrix, track_jac, track_kalman

__all__ = [
    "DEFAULT_CONTACT_IMPEDANCE",
    "EitError",
    "ForwardModel",
    "KalmanFilter",
    "LikelihoodEmission",
    "Mesh",
    "OnlineEstimate",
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
    "transition_matrix",
    "viterbi",
]
