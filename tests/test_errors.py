"""``et.track(..., errors="relative")``: channel errors in proportion to the model's empty-
surface voltage |v0_k| (docs/real-data.md, "What limits the circle").

Independent reference: the true positions of a simulated insulating disk on a finer CEM mesh
than the tracker's (so the tracker's model is not the data's), its frames given errors whose
size on channel k is proportional to |v0_k|, as the calibration of real data leaves them.
"""

from __future__ import annotations

import numpy as np
import pytest

import eittrack_rs as et
from eittrack_rs.track.likelihood import LikelihoodEmission, relative_weights

L = 16
PROTOCOL = et.Protocol.adjacent(L)


@pytest.fixture(scope="module")
def model():
    return et.disk_mesh(L, h0=0.12, electrode_width=0.1)


def disk_frames(seed: int, frames: int = 60, radius: float = 0.08):
    """A path (T, 2) of a random walk of step 0.05 within radius 0.75, and the absolute
    frames of an insulating disk of ``radius`` following it on a finer CEM mesh, with its
    empty-tank frame."""
    fine = et.disk_mesh(L, h0=0.06, electrode_width=0.1, seed=3)
    fwd = et.ForwardModel(fine, PROTOCOL)
    cent, size = fine.centroids, np.sqrt(fine.areas)
    rng = np.random.default_rng(seed)
    path = [np.array([0.3, -0.2])]
    for _ in range(frames - 1):
        q = path[-1] + rng.normal(scale=0.05, size=2)
        path.append(q if np.hypot(*q) < 0.75 else path[-1])
    path = np.array(path)
    # Each element's share inside the disk, linear over one element size at the edge.
    inside = np.clip(
        (radius - np.hypot(*(cent[None] - path[:, None]).transpose(2, 0, 1))) / size + 0.5, 0, 1
    )
    return path, fwd.solve_many(1.0 - inside * (1 - 1e-3)), fwd.solve(1.0), rng


def test_relative_errors_track_better_when_errors_are_relative(model):
    """Four sequences of the disk, each with errors of 3% of the signal's rms times
    |v0_k| / rms(v0) on channel k, tracked on a coarser mesh than the data's: the model's
    own mismatch is then relative too, and the relative model is the right one. Its mean
    position error over the four must be at most 0.9 of the absolute model's: measured 0.82
    here (seeds 0-3; 0.84 on seeds 4-7, 0.83 on 6-9; single sequences 0.71-0.98, hence the
    pooling and the margin). Both must track the disk (mean error below 0.05, a tenth of
    the walk's extent), so that neither side of the comparison is a failure; with the
    option ignored the ratio is 1 and the test fails."""
    fwd = et.ForwardModel(model, PROTOCOL)
    err = {"absolute": [], "relative": []}
    for seed in range(4):
        path, clean, v0, rng = disk_frames(seed)
        scale = np.abs(v0) / np.sqrt(np.mean(v0**2)) * np.sqrt(np.mean((clean - v0) ** 2))
        y = et.calibrate(clean + 0.03 * scale * rng.standard_normal(clean.shape), v0, fwd)
        for errors, out in err.items():
            res = et.track(y, model, protocol=PROTOCOL, contrast="insulating", errors=errors)
            assert res.info["errors"] == errors
            out.append(np.mean(np.hypot(*(res.centers - path).T)))
    mean = {k: float(np.mean(v)) for k, v in err.items()}
    assert max(mean.values()) < 0.05, mean
    assert mean["relative"] <= 0.9 * mean["absolute"], mean


def test_relative_weights_and_dictionary(model):
    """The relative model's dictionary is the absolute one's, channel k times
    rms(v0) / |v0_k|, renormalised; its frames are weighted alike."""
    absolute = LikelihoodEmission(model, protocol=PROTOCOL, contrast="insulating")
    relative = LikelihoodEmission(
        model, protocol=PROTOCOL, errors="relative", contrast="insulating"
    )
    v0 = et.ForwardModel(model, PROTOCOL).solve(1.0)
    w = np.sqrt(np.mean(v0**2)) / np.abs(v0)
    np.testing.assert_allclose(relative_weights(v0), w, rtol=1e-12)
    d = absolute.directions_ * absolute.norms_[:, None] * w
    np.testing.assert_allclose(relative.norms_, np.linalg.norm(d, axis=1), rtol=1e-10)
    np.testing.assert_allclose(relative.directions_, d / relative.norms_[:, None], atol=1e-12)
    y = np.random.default_rng(0).standard_normal((5, PROTOCOL.n_meas))
    np.testing.assert_array_equal(relative.weigh(y), y * w)
    assert absolute.weigh(y) is y


def test_bad_errors_are_named(model):
    y = np.zeros((3, PROTOCOL.n_meas))
    with pytest.raises(ValueError, match="errors"):
        et.track(y, model, protocol=PROTOCOL, errors="proportional")
    with pytest.raises(ValueError, match="channel 2"):
        relative_weights(np.array([1.0, -2.0, 0.0, 3.0]))
