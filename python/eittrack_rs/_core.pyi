"""Type stubs for the Rust extension. The public API wraps these in eittrack_rs."""

from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray
from typing_extensions import disjoint_base, final

__all__ = [
    "__version__",
    "EitError",
    "SingularSystemError",
    "DEFAULT_CONTACT_IMPEDANCE",
    "Mesh",
    "Protocol",
    "ForwardModel",
    "Transition",
    "KalmanFilter",
    "OnlineHmm",
    "ring_disk",
    "JointModel",
    "TargetScan",
    "mixture_log_lik",
    "fit_frames",
    "jac_matrix",
    "neighbour_stationary",
    "viterbi",
    "viterbi_batch",
    "forward_backward",
    "forward_step",
    "posterior_mean_batch",
    "posterior_batch",
    "log_likelihood_batch",
    "GaussianKernel",
    "BlockedTransition",
    "profiled_emission",
    "cell_emission",
    "cell_moments",
    "paper_log_emission",
    "neighbour_state_matrix",
    "profiled_log_likelihood",
    "noisy_frames",
    "track_simulated",
    "reconstruct_frames",
    "set_num_threads",
    "get_num_threads",
]

__version__: str
DEFAULT_CONTACT_IMPEDANCE: float

class EitError(ValueError): ...
class SingularSystemError(EitError): ...

_F64 = NDArray[np.float64]
# (frame, state, (mean x, mean y), spread)
_Estimate = tuple[int, int, tuple[float, float], float]
_I64 = NDArray[np.int64]

@disjoint_base
class Mesh:
    def __new__(cls, nodes: _F64, elements: _I64, electrodes: list[list[int]]) -> Mesh: ...
    @property
    def n_elements(self) -> int: ...
    @property
    def n_nodes(self) -> int: ...
    @property
    def n_electrodes(self) -> int: ...
    @property
    def n_reoriented(self) -> int: ...
    @property
    def nodes(self) -> _F64: ...
    @property
    def elements(self) -> _I64: ...
    @property
    def electrodes(self) -> list[_I64]: ...
    @property
    def centroids(self) -> _F64: ...
    @property
    def areas(self) -> _F64: ...
    @property
    def boundary_edges(self) -> _I64: ...
    def adjacency_csr(self) -> tuple[_I64, _I64]: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __hash__(self) -> int: ...

def ring_disk(n_rings: int, n_electrodes: int) -> Mesh: ...

@disjoint_base
class Protocol:
    def __new__(
        cls,
        drive_pairs: list[list[int]],
        meas_pairs: list[list[list[int]]],
        n_electrodes: Optional[int] = None,
    ) -> Protocol: ...
    @staticmethod
    def pyeit_std(n_electrodes: int, dist_exc: int, step_meas: int) -> Protocol: ...
    @property
    def n_meas(self) -> int: ...
    @property
    def n_electrodes(self) -> int: ...
    @property
    def drive_pairs(self) -> _I64: ...
    @property
    def meas_pairs(self) -> list[_I64]: ...
    def rows(self) -> _I64: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@disjoint_base
class ForwardModel:
    def __new__(
        cls, mesh: Mesh, protocol: Protocol, contact_impedance: Optional[_F64] = None
    ) -> ForwardModel: ...
    @property
    def n_meas(self) -> int: ...
    @property
    def contact_impedance(self) -> Optional[_F64]: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def solve(self, sigma: _F64) -> _F64: ...
    def solve_many(self, sigmas: _F64, threads: Optional[int] = None) -> _F64: ...
    def jacobian(self, sigma: _F64) -> _F64: ...
    def dictionary(self, background: _F64, target: float) -> _F64: ...

@final
class JointModel:
    """The K-target forward model (rank-2K Woodbury update) at one background."""

    def __new__(cls, forward: ForwardModel, background: _F64) -> JointModel: ...
    @property
    def n_meas(self) -> int: ...
    @property
    def n_elements(self) -> int: ...
    def contributions(self, set: list[int], target: float) -> _F64: ...
    def contributions_batch(self, sets: _I64, target: float) -> _F64: ...

@final
class TargetScan:
    """Each state's log-likelihood as one more target beside fitted others."""

    def __new__(cls, directions: _F64, scales: _F64 | None = None) -> TargetScan: ...
    def scan(
        self,
        y: _F64,
        signal: _F64,
        basis: _F64,
        sigma2: float,
        rho2: _F64,
        dof: float,
        prior: tuple[float, float] | None = None,
    ) -> tuple[_F64, _F64]: ...
    def amplitude_cost(
        self,
        x: _F64,
        signal2: _F64,
        sigma2: float,
        rho2: _F64,
        dof: float,
        prior: tuple[float, float],
    ) -> _F64: ...

def mixture_log_lik(
    resid2: _F64, signal2: _F64, sigma2: float, rho2: _F64, n_meas: int, dof: float
) -> _F64: ...
def fit_frames(
    frames: _F64, states: _I64, contributions: _F64, corrections: _F64
) -> tuple[_F64, _F64, _F64]: ...
def jac_matrix(jac: _F64, lam: float, p: float = 0.5) -> _F64: ...

@final
class Transition:
    def __new__(
        cls,
        n: int,
        indptr: _I64,
        indices: _I64,
        data: _F64,
        stationary: Optional[_F64] = None,
    ) -> Transition: ...
    @staticmethod
    def neighbour(mesh: Mesh) -> Transition: ...
    @staticmethod
    def gaussian(mesh: Mesh, step: float, cutoff: float = 3.0) -> Transition: ...
    @property
    def n_states(self) -> int: ...
    def csc(self) -> tuple[_I64, _I64, _F64]: ...
    def stationary(self) -> _F64: ...
    def predict_log(self, log_p: _F64) -> _F64: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class GaussianKernel:
    def __new__(cls, mesh: Mesh, radius: float) -> GaussianKernel: ...
    @property
    def n_states(self) -> int: ...
    @property
    def radius(self) -> float: ...
    def transition(self, step: float, cutoff: float = 3.0) -> Transition: ...
    def ring(self, step: float, shape: float, cutoff: float = 3.0) -> Transition: ...
    def log_likelihoods(
        self,
        log_emission: _F64,
        steps: list[float],
        shape: float = 0.0,
        cutoff: float = 3.0,
        log_prior: _F64 | None = None,
    ) -> _F64: ...

@final
class BlockedTransition:
    def __new__(cls, transition: Transition, blocks: _I64) -> BlockedTransition: ...
    @property
    def n_states(self) -> int: ...
    def viterbi(self, log_emission: _F64, log_prior: _F64) -> tuple[_I64, float]: ...

def neighbour_stationary(mesh: Mesh) -> _F64: ...
def viterbi(log_emission: _F64, transition: Transition, log_prior: _F64) -> tuple[_I64, float]: ...
def viterbi_batch(
    log_emission: _F64, transition: Transition, log_prior: _F64
) -> tuple[_I64, _F64]: ...
def forward_backward(
    log_emission: _F64, transition: Transition, log_prior: _F64, smooth: bool = True
) -> tuple[_F64, float]: ...
def posterior_mean_batch(
    log_emission: _F64, transition: Transition, log_prior: _F64, positions: _F64
) -> tuple[_F64, _F64]: ...
def posterior_batch(
    log_emission: _F64,
    transition: Transition,
    log_prior: _F64,
    positions: _F64,
    marginals: bool = False,
) -> tuple[_F64, _F64, _F64, Optional[_F64]]: ...
def log_likelihood_batch(log_emission: _F64, transition: Transition, log_prior: _F64) -> _F64: ...
def forward_step(transition: Transition, log_p: _F64, log_em: _F64) -> float: ...
def paper_log_emission(recon: _F64, log_pi: _F64, floor: float, sign: float) -> _F64: ...
def profiled_log_likelihood(y: _F64, d: _F64, variance: float) -> _F64: ...
def profiled_emission(
    y: _F64,
    d: _F64,
    noise_var: float,
    mismatch_var: Optional[float] = None,
    span: Optional[tuple[_F64, _F64]] = None,
) -> tuple[_F64, float]: ...
def cell_emission(
    y: _F64,
    d: _F64,
    scales: _F64,
    log_weights: _F64,
    cell_size: int,
    noise_var: float,
    mismatch_var: Optional[float] = None,
    amplitude: Optional[tuple[float, float]] = None,
    weight: Optional[float] = None,
    span: Optional[tuple[_F64, _F64]] = None,
) -> tuple[_F64, _F64, float, Optional[tuple[float, float]], Optional[float], float]: ...
def cell_moments(
    gamma: _F64,
    within: _F64,
    positions: _F64,
    log_weights: _F64,
    cell_size: int,
    marginals: bool = False,
) -> tuple[_F64, _F64, Optional[_F64]]: ...
def noisy_frames(
    dictionary: _F64, v0: _F64, paths: _I64, snr_db: float, seeds: NDArray[np.uint64]
) -> _F64: ...
def track_simulated(
    dictionary: _F64,
    v0: _F64,
    paths: _I64,
    snr_db: float,
    seeds: NDArray[np.uint64],
    *,
    h_jac: Optional[_F64] = None,
    kalman: Optional[KalmanFilter] = None,
    h_hmm: Optional[_F64] = None,
    transition: Optional[Transition] = None,
    log_pi: Optional[_F64] = None,
    floor: float = 1e-12,
    sign: float = 1.0,
) -> dict[str, Any]: ...
def reconstruct_frames(h: _F64, y: _F64) -> _F64: ...
def neighbour_state_matrix(transition: Transition) -> _F64: ...

@final
class KalmanFilter:
    def __new__(
        cls, a: _F64, jac: _F64, q: float = 1.0, r: float = 1.0, max_steps: int = 10000
    ) -> KalmanFilter: ...
    @property
    def n_gains(self) -> int: ...
    @property
    def converged(self) -> bool: ...
    @property
    def max_steps(self) -> int: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def gain(self, t: int) -> _F64: ...
    def filter(self, y: _F64) -> _F64: ...
    def filter_argmax(self, y: _F64, sign: float) -> _I64: ...

@final
class OnlineHmm:
    def __new__(
        cls,
        transition: Transition,
        weights: _F64,
        kind: str,
        positions: _F64,
        lag: int,
        log_prior: _F64,
        log_pi: Optional[_F64] = None,
        floor: float = 1e-12,
        sign: float = 1.0,
        variance: float = 1.0,
        amplitude: Optional[tuple[float, float]] = None,
        scales: Optional[_F64] = None,
        cell_size: int = 1,
        log_weights: Optional[_F64] = None,
        weight: float = 1.0,
    ) -> OnlineHmm: ...
    def update(self, y: _F64) -> tuple[_Estimate, Optional[_Estimate]]: ...
    def flush(self) -> list[_Estimate]: ...
    def reset(self, log_prior: Optional[_F64] = None) -> None: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def __setstate__(self, state: tuple[_F64, _F64, _F64, int, float]) -> None: ...
    @property
    def frames_seen(self) -> int: ...
    @property
    def log_likelihood(self) -> float: ...

def set_num_threads(n: Optional[int]) -> None: ...
def get_num_threads() -> int: ...
