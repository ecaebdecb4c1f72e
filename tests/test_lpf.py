"""Residual low-pass filter (kernels/lpf.py): recurrence (NumPy twin), step response, reset."""

from __future__ import annotations

import numpy as np
import warp as wp

from kresl_warp.config import NUM_JOINTS, LPFConfig
from kresl_warp.kernels.lpf import lpf_reset, lpf_step

ALPHA = LPFConfig().alpha


def lpf_np(r, r_prev, alpha):
    """NumPy twin, in float32 like the kernel."""
    a = np.float32(alpha)
    return a * r + (np.float32(1.0) - a) * r_prev


def test_default_alpha():
    assert ALPHA == 0.1


def test_matches_recurrence(device):
    rng = np.random.default_rng(0)
    n, steps = 256, 60
    state = wp.zeros((n, NUM_JOINTS), dtype=float, device=device)
    ref = np.zeros((n, NUM_JOINTS), np.float32)
    r_wp = wp.zeros((n, NUM_JOINTS), dtype=float, device=device)
    for _ in range(steps):
        r = rng.uniform(-0.05, 0.05, (n, NUM_JOINTS)).astype(np.float32)
        r_wp.assign(r)
        wp.launch(lpf_step, (n, NUM_JOINTS), inputs=[r_wp, ALPHA, state], device=device)
        ref = lpf_np(r, ref, ALPHA)
        np.testing.assert_allclose(state.numpy(), ref, rtol=1e-6, atol=1e-8)


def test_step_response_closed_form(device):
    """Unit step from rest: after k steps r_lpf = 1 - (1 - alpha)^k, every component."""
    n = 8
    state = wp.zeros((n, NUM_JOINTS), dtype=float, device=device)
    ones = wp.full((n, NUM_JOINTS), 1.0, dtype=float, device=device)
    for k in range(1, 101):
        wp.launch(lpf_step, (n, NUM_JOINTS), inputs=[ones, ALPHA, state], device=device)
        np.testing.assert_allclose(state.numpy(), 1.0 - (1.0 - ALPHA) ** k, atol=2e-6)


def test_reset_by_mask(device):
    rng = np.random.default_rng(1)
    n = 10
    before = rng.normal(size=(n, NUM_JOINTS)).astype(np.float32)
    state = wp.array(before, dtype=float, device=device)
    mask = np.zeros(n, np.int32)
    mask[[1, 4, 9]] = 1
    wp.launch(lpf_reset, (n, NUM_JOINTS), device=device,
              inputs=[wp.array(mask, dtype=wp.int32, device=device), state, 0.0])
    after = state.numpy()
    np.testing.assert_array_equal(after[mask == 1], 0.0)
    np.testing.assert_array_equal(after[mask == 0], before[mask == 0])


def test_graph_capture(device):
    n = 16
    state = wp.zeros((n, NUM_JOINTS), dtype=float, device=device)
    ones = wp.full((n, NUM_JOINTS), 1.0, dtype=float, device=device)
    wp.launch(lpf_step, (n, NUM_JOINTS), inputs=[ones, ALPHA, state], device=device)  # load
    with wp.ScopedCapture(device=device) as cap:
        wp.launch(lpf_step, (n, NUM_JOINTS), inputs=[ones, ALPHA, state], device=device)
    state.zero_()
    for _ in range(30):
        wp.capture_launch(cap.graph)
    np.testing.assert_allclose(state.numpy(), 1.0 - (1.0 - ALPHA) ** 30, atol=2e-6)
