"""Leg kinematics (kernels/ik.py, kresl_warp/kinematics.py) against independent references.

Success criteria: FK matches MuJoCo's and Newton's own forward kinematics of a1.xml to 1e-5 m;
IK inverts FK to 1e-5 rad (float32) over the reachable workspace; unreachable targets are flagged
and clamped to the workspace boundary in the same direction; the analytic Jacobian matches central
finite differences of a float64 NumPy twin of FK; a1.xml carries the published A1 numbers.

Runs: ``python -m pytest tests/test_kinematics.py -q``
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import warp as wp

from kresl_warp import kinematics as kin
from kresl_warp.kernels import ik

A1_XML = str(Path(kin.__file__).parent / "assets" / "a1.xml")
LEGS = ("FR", "FL", "RR", "RL")
JOINTS = [f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf")]
ABD_RANGE = (-0.802851, 0.802851)
HIP_RANGE = (-1.0472, 4.18879)
KNEE_RANGE = (-2.69653, -0.916298)

FK_TOL = 1e-5
"""[m] float32 FK vs the simulators' (float64 MuJoCo, float32 Newton) FK."""
IK_TOL = 1e-5
"""[rad] float32 round trip q -> FK -> IK; observed errors are ~1e-6 away from the singularities
excluded by :func:`_sample_q` (|leg-plane z| >= 5 cm, knee at least 1e-3 rad inside its limits)."""


# --------------------------------------------------------------------------------------------
# float64 NumPy twin of the kernels
# --------------------------------------------------------------------------------------------
def _leg_plane(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leg-plane (x, z) of every foot. q: (N, 12) -> two (N, 4) arrays."""
    q = q.reshape(-1, 4, 3)
    q1, q12 = q[..., 1], q[..., 1] + q[..., 2]
    x = -kin.L_THIGH * np.sin(q1) - kin.L_CALF * np.sin(q12)
    z = -kin.L_THIGH * np.cos(q1) - kin.L_CALF * np.cos(q12)
    return x, z


def fk_np(q: np.ndarray) -> np.ndarray:
    """Foot centres in the trunk frame. q: (N, 12) -> (N, 4, 3), float64."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 12)
    x, z = _leg_plane(q)
    q0 = q.reshape(-1, 4, 3)[..., 0]
    a = kin.LEG_SIDES * kin.ABD_OFFSET
    c0, s0 = np.cos(q0), np.sin(q0)
    rel = np.stack([x, c0 * a - s0 * z, s0 * a + c0 * z], axis=-1)
    return kin.HIP_OFFSETS + rel


def _sample_q(rng: np.random.Generator, n: int, ik_safe: bool = False) -> np.ndarray:
    """n joint vectors uniform within the joint limits. Shape: (n, 12).

    With ``ik_safe`` keep only the IK branch (foot at least 5 cm below the abduction axis in the
    leg plane, away from the abduction singularity) and knees 1e-3 rad inside their limits.
    """
    out = []
    while sum(len(o) for o in out) < n:
        lo = np.tile([ABD_RANGE[0], HIP_RANGE[0], KNEE_RANGE[0]], 4)
        hi = np.tile([ABD_RANGE[1], HIP_RANGE[1], KNEE_RANGE[1]], 4)
        if ik_safe:
            lo[2::3] += 1e-3
            hi[2::3] -= 1e-3
        q = rng.uniform(lo, hi, size=(4 * n, 12))
        if ik_safe:
            _, z = _leg_plane(q)
            q = q[np.all(z <= -0.05, axis=1)]
        out.append(q)
    return np.concatenate(out)[:n]


# --------------------------------------------------------------------------------------------
# (a) FK against the simulators
# --------------------------------------------------------------------------------------------
def test_fk_matches_numpy_twin(device):
    q = _sample_q(np.random.default_rng(0), 200)
    np.testing.assert_allclose(kin.foot_positions(q, device=device), fk_np(q), atol=FK_TOL, rtol=0)


def test_fk_matches_mujoco(device):
    model = mujoco.MjModel.from_xml_path(A1_XML)
    data = mujoco.MjData(model)
    adr = [model.joint(name).qposadr[0] for name in JOINTS]
    q = _sample_q(np.random.default_rng(1), 100)
    ref = np.zeros((len(q), 4, 3))
    for n, qn in enumerate(q):
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0  # free joint quaternion, wxyz: identity, trunk at the origin
        data.qpos[adr] = qn
        mujoco.mj_kinematics(model, data)
        for k, leg in enumerate(LEGS):
            ref[n, k] = data.site(f"{leg}_foot").xpos
    np.testing.assert_allclose(kin.foot_positions(q, device=device), ref, atol=FK_TOL, rtol=0)


@pytest.fixture(scope="module")
def newton_a1():
    import newton

    builder = newton.ModelBuilder()
    builder.add_mjcf(A1_XML)
    return builder.finalize(device="cpu")


def test_fk_matches_newton(device, newton_a1):
    import newton

    model = newton_a1
    joint_labels = list(model.joint_label)
    body_labels = list(model.body_label)
    q_start = model.joint_q_start.numpy()

    def index(labels: list[str], name: str) -> int:
        return next(i for i, lab in enumerate(labels) if lab.split("/")[-1] == name)

    def joint_index(name: str) -> int:
        return index(joint_labels, name)

    adr = [q_start[joint_index(name)] for name in JOINTS]
    free = q_start[joint_index("floating_base")]
    calf = [index(body_labels, f"{leg}_calf") for leg in LEGS]

    q = _sample_q(np.random.default_rng(2), 100)
    state = model.state()
    joint_q = model.joint_q.numpy().copy()
    joint_q[free : free + 7] = [0, 0, 0, 0, 0, 0, 1]  # p, quat xyzw: identity, trunk at the origin
    ref = np.zeros((len(q), 4, 3))
    for n, qn in enumerate(q):
        joint_q[adr] = qn
        newton.eval_fk(model, wp.array(joint_q, dtype=float, device="cpu"), model.joint_qd, state)
        body_q = state.body_q.numpy()[calf].astype(np.float64)  # [p(3), quat xyzw(4)]
        for k in range(4):
            p, (qx, qy, qz, qw) = body_q[k, :3], body_q[k, 3:]
            # third column of the rotation matrix of a unit quaternion, times -0.2
            col_z = np.array(
                [2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)]
            )
            ref[n, k] = p - kin.L_CALF * col_z
    np.testing.assert_allclose(kin.foot_positions(q, device=device), ref, atol=FK_TOL, rtol=0)


# --------------------------------------------------------------------------------------------
# (b) IK inverts FK
# --------------------------------------------------------------------------------------------
def test_ik_round_trip(device):
    q = _sample_q(np.random.default_rng(3), 2000, ik_safe=True)
    q_ik, unreachable = kin.joint_angles(kin.foot_positions(q, device=device), device=device)
    assert not unreachable.any()
    np.testing.assert_allclose(q_ik, q, atol=IK_TOL, rtol=0)
    # from float64 targets too (no FK rounding in the input)
    q_ik, unreachable = kin.joint_angles(fk_np(q), device=device)
    assert not unreachable.any()
    np.testing.assert_allclose(q_ik, q, atol=IK_TOL, rtol=0)


def test_ik_stand_pose(device):
    stand = np.tile([0.0, 0.9, -1.8], 4)
    q, unreachable = kin.joint_angles(kin.foot_positions(stand, device=device), device=device)
    assert q.shape == (12,) and unreachable.shape == (4,) and not unreachable.any()
    np.testing.assert_allclose(q, stand, atol=IK_TOL)


def test_ik_knee_always_in_range(device):
    rng = np.random.default_rng(4)
    feet = kin.HIP_OFFSETS + rng.uniform(-0.6, 0.6, size=(500, 4, 3))
    q, _ = kin.joint_angles(feet, device=device)
    assert np.all(np.isfinite(q))
    knee = q[:, 2::3]
    assert np.all(knee >= KNEE_RANGE[0] - 1e-6) and np.all(knee <= KNEE_RANGE[1] + 1e-6)


def test_flat_kernel_matches(device):
    """joint_angles_flat_kernel ((N, 12) floats in) matches joint_angles_kernel ((N, 4) vec3 in)."""
    rng = np.random.default_rng(5)
    feet = (kin.HIP_OFFSETS + rng.uniform(-0.4, 0.4, size=(64, 4, 3))).astype(np.float32)
    q_ref, flag_ref = kin.joint_angles(feet, device=device)
    flat = wp.array(feet.reshape(64, 12), dtype=float, device=device)
    q = wp.empty((64, 12), dtype=float, device=device)
    flag = wp.empty((64, 4), dtype=wp.int32, device=device)
    wp.launch(
        ik.joint_angles_flat_kernel, dim=(64, 4), inputs=[flat], outputs=[q, flag], device=device
    )
    np.testing.assert_allclose(q.numpy(), q_ref, atol=1e-6, rtol=0)
    np.testing.assert_array_equal(flag.numpy().astype(bool), flag_ref)


def test_kernels_replay_in_a_captured_graph(device):
    """FK -> IK -> Jacobian captured once (CUDA graph / Warp CPU capture), replayed on new inputs."""
    n = 16
    q_in = wp.zeros((n, 12), dtype=float, device=device)
    feet = wp.zeros((n, 4), dtype=wp.vec3, device=device)
    q_out = wp.zeros((n, 12), dtype=float, device=device)
    flag = wp.zeros((n, 4), dtype=wp.int32, device=device)
    jac = wp.zeros((n, 4), dtype=wp.mat33, device=device)

    def step():
        wp.launch(ik.foot_positions_kernel, dim=(n, 4), inputs=[q_in], outputs=[feet], device=device)
        wp.launch(
            ik.joint_angles_kernel, dim=(n, 4), inputs=[feet], outputs=[q_out, flag], device=device
        )
        wp.launch(ik.foot_jacobians_kernel, dim=(n, 4), inputs=[q_out], outputs=[jac], device=device)

    step()  # load the module before capturing
    with wp.ScopedCapture(device=device) as capture:
        step()
    for seed in range(2):
        q = _sample_q(np.random.default_rng(seed + 10), n, ik_safe=True).astype(np.float32)
        q_in.assign(q)
        wp.capture_launch(capture.graph)
        np.testing.assert_allclose(q_out.numpy(), q, atol=IK_TOL, rtol=0)
        assert not flag.numpy().any()
        np.testing.assert_allclose(jac.numpy(), kin.foot_jacobians(q, device=device), atol=1e-6)


# --------------------------------------------------------------------------------------------
# (c) unreachable targets are flagged and clamped
# --------------------------------------------------------------------------------------------
def _shoulders(q: np.ndarray) -> np.ndarray:
    """Thigh-joint positions in the trunk frame. q: (N, 12) -> (N, 4, 3)."""
    q0 = q.reshape(-1, 4, 3)[..., 0]
    a = kin.LEG_SIDES * kin.ABD_OFFSET
    return kin.HIP_OFFSETS + np.stack([np.zeros_like(q0), np.cos(q0) * a, np.sin(q0) * a], axis=-1)


def _unabducted_shoulders() -> np.ndarray:
    """Thigh-joint positions at zero abduction. Shape: (4, 3)."""
    zeros = np.zeros(4)
    return kin.HIP_OFFSETS + np.stack([zeros, kin.LEG_SIDES * kin.ABD_OFFSET, zeros], -1)


def test_far_target_clamped_to_max_reach(device):
    rng = np.random.default_rng(6)
    n = 200
    u = rng.normal(size=(n, 4, 3))
    u[..., 2] = -np.abs(u[..., 2]) - 0.5  # downward-ish, so the y-z projection clears the offset
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    shoulder0 = _unabducted_shoulders()
    target = shoulder0 + 1.0 * u  # 1 m from the (unabducted) thigh joint
    q, unreachable = kin.joint_angles(target, device=device)
    assert unreachable.all()
    np.testing.assert_allclose(q[:, 2::3], KNEE_RANGE[1], atol=1e-5)  # knee at its extension limit

    foot = fk_np(q)
    sh = _shoulders(q)
    reach, want = foot - sh, target - sh
    np.testing.assert_allclose(np.linalg.norm(reach, axis=-1), kin.R_MAX, atol=1e-5)
    norms = np.linalg.norm(reach, axis=-1) * np.linalg.norm(want, axis=-1)
    cos_angle = np.sum(reach * want, -1) / norms
    np.testing.assert_allclose(cos_angle, 1.0, atol=1e-6)  # same direction from the thigh joint


def test_straight_down_far_target(device):
    """A foot 1 m below each thigh joint: flagged, clamped straight down to R_MAX.

    Straight down means q0 = 0 and q1 + q2 / 2 = 0.
    """
    below = _unabducted_shoulders() + [0.0, 0.0, -1.0]
    q, unreachable = kin.joint_angles(below, device=device)
    assert unreachable.all()
    expect = _unabducted_shoulders() + [0.0, 0.0, -kin.R_MAX]
    np.testing.assert_allclose(kin.foot_positions(q, device=device), expect, atol=1e-5)
    np.testing.assert_allclose(q[0::3], 0.0, atol=1e-6)
    np.testing.assert_allclose(q[1::3] + 0.5 * q[2::3], 0.0, atol=1e-5)


def test_too_close_and_inside_offset_circle(device):
    side_a = kin.LEG_SIDES * kin.ABD_OFFSET
    zeros = np.zeros(4)
    # 1 cm below the thigh joint: closer than the folded knee allows -> clamped out to R_MIN
    close = kin.HIP_OFFSETS + np.stack([zeros, side_a, -0.01 * np.ones(4)], -1)
    # the hip joint itself: inside the abduction offset circle (and too close)
    inside = kin.HIP_OFFSETS.copy()
    q, unreachable = kin.joint_angles(np.stack([close, inside]), device=device)
    assert unreachable.all() and np.all(np.isfinite(q))
    reach = np.linalg.norm(fk_np(q) - _shoulders(q), axis=-1)
    np.testing.assert_allclose(reach, kin.R_MIN, atol=1e-5)
    np.testing.assert_allclose(fk_np(q[0])[0], close + [0, 0, 0.01 - kin.R_MIN], atol=1e-5)


# --------------------------------------------------------------------------------------------
# (d) Jacobian against finite differences
# --------------------------------------------------------------------------------------------
def test_jacobian_matches_finite_differences(device):
    q = _sample_q(np.random.default_rng(7), 100)
    jac = kin.foot_jacobians(q, device=device)
    assert jac.shape == (100, 4, 3, 3)
    h = 1e-6
    fd = np.zeros((100, 4, 3, 3))
    for c in range(3):
        dq = np.zeros(12)
        dq[c::3] = h
        fd[..., c] = (fk_np(q + dq) - fk_np(q - dq)) / (2 * h)
    np.testing.assert_allclose(jac, fd, atol=1e-5, rtol=0)


# --------------------------------------------------------------------------------------------
# (e) the model file carries the published A1 numbers
# --------------------------------------------------------------------------------------------
def test_model_matches_published_a1():
    model = mujoco.MjModel.from_xml_path(A1_XML)
    for k, leg in enumerate(LEGS):
        side = kin.LEG_SIDES[k]
        np.testing.assert_allclose(model.body(f"{leg}_hip").pos, kin.HIP_OFFSETS[k], atol=1e-12)
        thigh = model.body(f"{leg}_thigh").pos
        np.testing.assert_allclose(thigh, [0, side * 0.08505, 0], atol=1e-12)
        np.testing.assert_allclose(model.body(f"{leg}_calf").pos, [0, 0, -0.2], atol=1e-12)
        np.testing.assert_allclose(model.site(f"{leg}_foot").pos, [0, 0, -0.2], atol=1e-12)
        assert model.geom(f"{leg}_foot_geom").size[0] == pytest.approx(kin.FOOT_RADIUS)
        knee = model.jnt_range[model.joint(f"{leg}_calf_joint").id]
        np.testing.assert_allclose(knee, kin.KNEE_RANGE)
    # published: hips at (+-0.183, +-0.047), abduction offset 0.08505, thigh 0.2, calf 0.2
    assert abs(kin.HIP_OFFSETS[:, 0]).tolist() == [0.183] * 4
    assert abs(kin.HIP_OFFSETS[:, 1]).tolist() == [0.047] * 4
    assert (kin.ABD_OFFSET, kin.L_THIGH, kin.L_CALF) == (0.08505, 0.2, 0.2)
    # mass: trunk 4.713 kg, total 12.453 kg (published A1: ~12 kg)
    assert model.body("trunk").mass[0] == pytest.approx(4.713)
    total = float(model.body_mass.sum())
    assert total == pytest.approx(12.453, abs=1e-6)
    assert abs(total - 12.0) < 0.5


# --------------------------------------------------------------------------------------------
# wrappers: shapes and validation
# --------------------------------------------------------------------------------------------
def test_wrapper_shapes_and_inputs(device):
    q = _sample_q(np.random.default_rng(8), 3)
    feet = kin.foot_positions(q, device=device)
    assert feet.shape == (3, 4, 3) and feet.dtype == np.float32
    assert kin.foot_positions(q[0], device=device).shape == (4, 3)
    assert kin.foot_jacobians(q[0], device=device).shape == (4, 3, 3)
    # wp.array inputs, and the flat (N, 12) foot layout
    feet_wp = wp.array(feet, dtype=wp.vec3, device=device)
    q_wp = wp.array(q, dtype=float, device=device)
    np.testing.assert_array_equal(kin.foot_positions(q_wp, device=device), feet)
    q_a, f_a = kin.joint_angles(feet_wp, device=device)
    q_b, f_b = kin.joint_angles(feet.reshape(3, 12), device=device)
    assert q_a.shape == (3, 12) and f_a.shape == (3, 4) and f_a.dtype == bool
    np.testing.assert_array_equal(q_a, q_b)
    np.testing.assert_array_equal(f_a, f_b)
    assert kin.foot_positions(np.zeros((0, 12)), device=device).shape == (0, 4, 3)


@pytest.mark.parametrize("bad", [np.zeros(11), np.zeros((2, 4, 3)), np.zeros((2, 13))])
def test_bad_joint_shapes_raise(bad):
    with pytest.raises(ValueError, match="shape"):
        kin.foot_positions(bad)
    with pytest.raises(ValueError, match="shape"):
        kin.foot_jacobians(bad)


@pytest.mark.parametrize("bad", [np.zeros((4, 4)), np.zeros((2, 3, 3)), np.zeros(3)])
def test_bad_feet_shapes_raise(bad):
    with pytest.raises(ValueError, match="shape"):
        kin.joint_angles(bad)


def test_non_numeric_input_raises():
    with pytest.raises(ValueError, match="numeric"):
        kin.foot_positions(["a"] * 12)
