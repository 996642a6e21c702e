"""eittrack-rs: track a moving target on a conductive surface from EIT voltage frames.

import eittrack_rs as et
mesh = et.disk_mesh(16, h0=0.212)
result = et.track(y, mesh)       # y: (T, n_meas) difference voltages
result.centers, result.spread    # the posterior mean and its error bar

Threads: every kernel uses at most ``get_num_threads()`` threads, by default the CPUs this
process may run on; ``set_num_threads(n)`` changes it for the whole package, and the
environment variable ``EITTRACK_NUM_THREADS`` sets it at import. Each kernel decides for
itself whether its work is worth splitting, so the default is never slower than one thread.
"""

from . import track  # the subpackage, callable as et.track(y, mesh): the recommended tracker
from ._core import (
    DEFAULT_CONTACT_IMPEDANCE,
    EitError,
    SingularSystemError,
    __version__,
    get_num_threads,
    set_num_threads,
)
from .io import calibrate, from_eidors_layout
from .model import ForwardModel, Mesh, Protocol, disk_mesh, jac_matrix, ring_disk_mesh
from .track import (
    AutoTracker,
    KalmanFilter,
    LikelihoodEmission,
    MultiTrackResult,
    OnlineEstimate,
    OnlineMultiTracker,
    OnlineTracker,
    TrackResult,
    auto_state_mesh,
    estimate_step,
    estimate_step_ml,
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
    "AutoTracker",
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
    "auto_state_mesh",
    "calibrate",
    "disk_mesh",
    "estimate_step",
    "estimate_step_ml",
    "forward_backward",
    "forward_filter",
    "from_eidors_layout",
    "get_num_threads",
    "jac_matrix",
    "ring_disk_mesh",
    "set_num_threads",
    "track",
    "track_hmm",
    "track_jac",
    "track_kalman",
    "track_multi",
    "transition_matrix",
    "viterbi",
]
