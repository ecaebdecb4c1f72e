"""Gait generator (kernels/gait.py) against its NumPy twin and the SPEC gait table."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from kresl_warp.config import GAITS, LEG_NAMES, gait
from kresl_warp.kernels.gait import gait_advance, gait_arrays, gait_phase, gait_reset, gait_state

DT = 0.005
"""Control step (200 Hz) [s]."""


# ----------------------------------------------------------------------------------------------
# NumPy twin (float64)
# ----------------------------------------------------------------------------------------------


def gait_np(t, theta, t_stance, r_swing):
    """SPEC formulas. t, t_stance, r_swing: (N,); theta: (N, 4) -> phi, phi_norm, swing (N, 4)."""
    t = np.asarray(t, np.float64)[:, None]
    r = np.asarray(r_swing, np.float64)[:, None]
    ts = np.asarray(t_stance, np.float64)[:, None]
    t_swing = ts / (1.0 - r) * r
    t_step = ts + t_swing
    phi = np.mod(np.asarray(theta, np.float64) + t / t_step, 1.0)
    swing = phi <= r
    norm = np.where(swing, 1.0 + phi / r, (phi - r) / (1.0 - r))
    return phi, norm, swing.astype(np.int32)


def _params_np(names):
    rows = [GAITS[n] if isinstance(n, str) else n for n in names]
    theta = np.array([p.theta for p in rows])
    return theta, np.array([p.t_stance for p in rows]), np.array([p.r_swing for p in rows])


def _run_phase(t, names, device):
    n = len(names)
    g = gait_state(list(names), n, device)
    g.t.assign(np.asarray(t, np.float32))
    wp.launch(gait_phase, (n, 4), inputs=[g], device=device)
    return g.phase.numpy().copy(), g.phase_norm.numpy().copy(), g.swing.numpy().copy()


def _assert_matches_twin(t, names, phase, norm, swing, tol=2e-5):
    theta, t_stance, r_swing = _params_np(names)
    phi_ref, norm_ref, swing_ref = gait_np(np.asarray(t, np.float32), theta, t_stance, r_swing)
    # Phase on the circle.
    dphi = np.abs(phase - phi_ref)
    assert np.minimum(dphi, 1.0 - dphi).max() < tol
    # Mask and normalised phase exactly where float32 cannot flip the side of a boundary.
    r = r_swing[:, None]
    clear = (np.abs(phi_ref - r) > 1e-4) & (phi_ref > 1e-4) & (phi_ref < 1.0 - 1e-4)
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(swing[clear], swing_ref[clear])
    np.testing.assert_allclose(norm[clear], norm_ref[clear], atol=tol / r.min())


# ----------------------------------------------------------------------------------------------
# Tests
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(GAITS))
def test_phase_matches_formula(device, name):
    rng = np.random.default_rng(1)
    t = rng.uniform(0.0, 20.0, 2000)
    phase, norm, swing = _run_phase(t, [name] * len(t), device)
    _assert_matches_twin(t, [name] * len(t), phase, norm, swing)


def test_mixed_gaits_in_one_batch(device):
    rng = np.random.default_rng(2)
    pool = ["walk", "trot", "bound", gait("trot", t_stance=0.2)]
    names = [pool[i] for i in rng.integers(0, len(pool), 3000)]
    t = rng.uniform(0.0, 20.0, len(names))
    phase, norm, swing = _run_phase(t, names, device)
    _assert_matches_twin(t, names, phase, norm, swing)


def _cycle(name, device, samples=4000):
    """Phases over one step cycle at mid-sample times (never on a boundary)."""
    g = GAITS[name]
    t = (np.arange(samples) + 0.5) / samples * g.t_step
    return _run_phase(t, [name] * samples, device)


def test_trot_diagonal_pairs(device):
    _, _, swing = _cycle("trot", device)
    fr, fl, rr, rl = (swing[:, LEG_NAMES.index(n)] for n in ("FR", "FL", "RR", "RL"))
    np.testing.assert_array_equal(fr, rl)
    np.testing.assert_array_equal(fl, rr)
    assert not np.any(fr & fl)  # the two diagonals never swing together
    assert fr.any() and fl.any()
    # Each diagonal swings r_swing of the cycle.
    assert abs(fr.mean() - GAITS["trot"].r_swing) < 1e-3


def test_bound_front_and_rear_pairs(device):
    _, _, swing = _cycle("bound", device)
    fr, fl, rr, rl = (swing[:, LEG_NAMES.index(n)] for n in ("FR", "FL", "RR", "RL"))
    np.testing.assert_array_equal(fr, fl)
    np.testing.assert_array_equal(rr, rl)
    assert not np.any(fr & rr)
    assert fr.any() and rr.any()
    assert abs(fr.mean() - GAITS["bound"].r_swing) < 1e-3


def test_walk_four_beat_order(device):
    g = GAITS["walk"]
    # Swing starts when phi wraps to 0, i.e. at cycle fraction (1 - theta_i) mod 1.
    onset = np.mod(1.0 - np.array(g.theta), 1.0)
    expected = [LEG_NAMES[i] for i in np.argsort(onset)]
    assert expected == ["FR", "RR", "FL", "RL"]  # what the SPEC table gives

    _, _, swing = _cycle("walk", device)
    assert swing.sum(axis=1).max() == 1  # one leg in the air at a time
    assert swing.sum(axis=1).min() == 1  # r_swing = 0.25: always exactly one
    starts = np.flatnonzero(np.any(np.diff(swing, axis=0) == 1, axis=1)) + 1
    order = [LEG_NAMES[int(np.argmax(swing[k]))] for k in starts]
    first = [LEG_NAMES[int(np.argmax(swing[0]))]]  # FR swings from t = 0
    assert first + order == expected


@pytest.mark.parametrize("name", list(GAITS))
def test_normalised_phase_ranges(device, name):
    rng = np.random.default_rng(3)
    t = rng.uniform(0.0, 10.0, 4000)
    phase, norm, swing = _run_phase(t, [name] * len(t), device)
    st = swing == 0
    assert st.any() and (~st).any()
    assert np.all((norm[st] > 0.0) & (norm[st] <= 1.0))
    assert np.all((norm[~st] >= 1.0) & (norm[~st] <= 2.0))
    # Swing is strictly above 1 except exactly at phi == 0 (where stance ends at 1 too).
    assert np.all((norm[~st] > 1.0) | (phase[~st] == 0.0))
    assert np.all((phase >= 0.0) & (phase < 1.0))


def test_advance_tracks_wall_time(device):
    """20 000 control steps (100 s): the wrapped float32 clock stays within 1e-3 of a cycle
    (< 0.5 ms) of the exact phases; an unwrapped float32 clock drifts ~3e-2 of a trot cycle."""
    names = ["walk", "trot", "bound", gait("trot", t_stance=0.2)] * 4
    n = len(names)
    g = gait_state(names, n, device)
    t, phase = g.t, g.phase
    steps = 20000
    for _ in range(steps):
        wp.launch(gait_advance, n, inputs=[g, DT], device=device)
    wp.launch(gait_phase, (n, 4), inputs=[g], device=device)
    th, ts, rs = _params_np(names)
    t_step = ts / (1.0 - rs)
    assert np.all((t.numpy() >= 0.0) & (t.numpy() < t_step))
    phi_ref, _, _ = gait_np(np.full(n, steps * DT), th, ts, rs)
    d = np.abs(phase.numpy() - phi_ref)
    assert np.minimum(d, 1.0 - d).max() < 1e-3


def test_reset_by_mask(device):
    n = 6
    t = wp.array(np.arange(1, n + 1, dtype=np.float32) * 0.01, dtype=float, device=device)
    mask = wp.array(np.array([1, 0, 1, 0, 0, 1], np.int32), dtype=wp.int32, device=device)
    wp.launch(gait_reset, n, inputs=[t, mask, 0.0], device=device)
    np.testing.assert_allclose(t.numpy(), [0.0, 0.02, 0.0, 0.04, 0.05, 0.0], atol=1e-7)


def test_graph_capture(device):
    """advance + phase captured once and replayed == the same launches run eagerly."""
    names = ["walk", "trot", "bound"] * 3
    n = len(names)
    g = gait_state(names, n, device)
    t, phase = g.t, g.phase

    def step():
        wp.launch(gait_advance, n, inputs=[g, DT], device=device)
        wp.launch(gait_phase, (n, 4), inputs=[g], device=device)

    step()  # load the module before capture
    with wp.ScopedCapture(device=device) as cap:
        step()
    t.zero_()
    for _ in range(37):
        wp.capture_launch(cap.graph)
    th, ts, rs = _params_np(names)
    phi_ref, norm_ref, _ = gait_np(np.full(n, 37 * DT), th, ts, rs)
    d = np.abs(phase.numpy() - phi_ref)
    assert np.minimum(d, 1.0 - d).max() < 1e-5


def test_gait_arrays(device):
    theta, t_stance, r_swing = gait_arrays("trot", 5, device)
    assert theta.shape == (5, 4) and t_stance.shape == (5,) and r_swing.shape == (5,)
    np.testing.assert_allclose(theta.numpy(), np.tile(GAITS["trot"].theta, (5, 1)))
    theta, t_stance, _ = gait_arrays(["walk", gait("trot", t_stance=0.2)], 2, device)
    np.testing.assert_allclose(t_stance.numpy(), [0.3, 0.2])
    with pytest.raises(ValueError):
        gait_arrays("gallop", 2, device)
    with pytest.raises(ValueError):
        gait_arrays(["walk"], 2, device)
    with pytest.raises(ValueError):
        gait_arrays(gait("trot", r_swing=1.0), 2, device)
