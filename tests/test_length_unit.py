"""The mesh's length unit changes nothing but the lengths: the same tank meshed in metres
(the unit disk scaled by 0.05) or in twentieths (by 20). The 2-D FEM is invariant under
scaling the nodes, so the frames are the same; the trackers' every length must scale with
the mesh (the references: the same call on the unit mesh)."""

import numpy as np
import pytest
from checks import walk_frames

import eittrack_rs as et
from eittrack_rs.experiment.multi import sequence


@pytest.fixture(scope="module")
def single():
    """A 96-element ring disk, frames from a 600-element one (60 frames at 40 dB)."""
    y, _ = walk_frames(et.ring_disk_mesh(10), 40.0, 1, 60, seed=3)
    return et.ring_disk_mesh(4), y[0]


@pytest.mark.parametrize("scale", [0.05, 20.0])
def test_et_track_does_not_depend_on_the_length_unit(single, scale):
    """Every choice ``et.track`` makes (the step search's range in element sizes and domain
    diameters, the walk, the state mesh) scales with the mesh: positions, spreads and step
    scaled, to rounding (measured 1e-13 of the scale on the experiment's sequences; 1e-9
    here). The online tracker, calibrated on the same frames, the same way. (The
    multi-target tracker's lengths were absolute until the tenth session: below.)"""
    mesh, y = single
    scaled = et.Mesh(mesh.nodes * scale, mesh.elements, mesh.electrodes)
    ref, got = et.track(y, mesh), et.track(y, scaled)
    np.testing.assert_allclose(got.centers, ref.centers * scale, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(got.spread, ref.spread * scale, rtol=0, atol=1e-9 * scale)
    assert got.info["step"] == pytest.approx(ref.info["step"] * scale, rel=1e-9)
    out = []
    for m in (mesh, scaled):
        ot = et.OnlineTracker(m, emission="likelihood", lag=3)
        ot.calibrate(y)
        out.append([ot.update(f) for f in y[:20]])
    for (fa, sa), (fb, sb) in zip(out[1], out[0]):
        for a, b in ((fa, fb), (sa, sb)) if sb is not None else ((fa, fb),):
            assert a.frame == b.frame and a.state == b.state
            np.testing.assert_allclose(a.center, b.center * scale, rtol=0, atol=1e-9 * scale)
            assert a.spread == pytest.approx(b.spread * scale, rel=1e-6)


@pytest.mark.parametrize("scale", [0.05, 20.0])
def test_track_multi_does_not_depend_on_the_length_unit(small_setup, scale):
    """Every length ``track_multi`` uses (the closed radius around a track, the local
    correction's neighbourhood, the walk's step and its range, the Viterbi cells) is in
    units of the domain's radius, so the tracks are the same, scaled. Not to the last bit:
    the coordinate ascent does not converge (docs/multi-target.md), and the scaled FEM's
    rounding can take an intermediate sweep elsewhere (measured here: the same states and
    step, positions within 5e-14 domain radii; with a local correction's radius of 0.2
    instead, the refined step 0.3 % apart and positions within 7e-4); the bounds, 2 % and
    0.01, are far below what wrong lengths do (before the tenth session they were absolute:
    a mesh of radius 0.05 raised an error from the joint model, every state being closed to
    every other, and on one of radius 20 three targets in 27 of these 60 frames for two, the
    walk's step pinned at its absolute floor, 0.001 domain radii)."""
    from eittrack_rs.track import multi

    s = small_setup
    _, y = sequence(s, 3, 0, 0)
    y = y[:60]
    sm = s.model.state_mesh
    scaled = et.Mesh(sm.nodes * scale, sm.elements, sm.electrodes)
    ref = et.track_multi(y, sm, state_mesh=None)
    got = et.track_multi(y, scaled, state_mesh=None)
    assert ref.counts.max() >= 2  # the case: several targets at once
    np.testing.assert_array_equal(got.counts, ref.counts)
    err = [np.abs(a / scale - b).max() for a, b in zip(got.centers, ref.centers) if len(a)]
    assert max(err) < 0.01, max(err)
    assert got.step / scale == pytest.approx(ref.step, rel=0.02)
    # A target's amplitude prior is in units of area: it scales as the area does.
    a0, spread = ref.amplitude_prior
    assert np.array(got.amplitude_prior) / scale**2 == pytest.approx([a0, spread], rel=0.02)
    online = []
    for mesh, area in ((sm, 1.0), (scaled, scale**2)):
        ot = et.OnlineMultiTracker(mesh, state_mesh=None, lag=2)
        for name in ("noise_var", "mismatch_ratio", "mismatch_dof"):
            setattr(ot, name, getattr(ref, name))
        ot.amplitude_prior = (a0 * area, spread * area)
        online.append([o for o in (ot.update(f) for f in y[:30]) if o is not None])
    assert ot.step == pytest.approx(multi.INITIAL_STEP * scale)
    assert len(online[1]) == len(online[0]) == 28
    for (_, ca, _), (_, cb, _) in zip(online[1], online[0]):
        assert len(ca) == len(cb)
        if len(ca):
            assert np.abs(ca / scale - cb).max() < 0.01
