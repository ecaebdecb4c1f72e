"""Convex-MPC stance forces (kresl_warp.mpc): the QP against an independent build and solve.

The reference QP here is written from the definition, not from the module: continuous A/B in
explicit loops, zero-order hold by ``scipy.linalg.expm``, condensing by explicit block loops over
all 12 forces a step (swing legs pinned to zero by bounds, as motion_imitation does), solved by
OSQP at tight tolerance with polishing, and accepted only if its KKT residuals are small.
CPU only; runs in well under a minute.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

from kresl_warp.mpc import ConvexMPCConfig, PIQPSettings, a1_rigid_body, stance_forces
from kresl_warp.mpc import qp as mpc_qp
from kresl_warp.mpc import srb
from kresl_warp.mpc.rigid_body import A1_XML

G = 9.81
H, DT = 10, 0.025
Q = np.array([5, 5, 0.2, 0, 0, 10, 0, 0, 1, 1, 1, 0, 0], dtype=float)
ALPHA = 1e-5
MU = 0.45

BODY = a1_rigid_body()
M = BODY.mass
# Nominal stand: foot centres relative to the whole-body CoM (from MuJoCo in test_a1_rigid_body).
HIP_XY = np.array([[0.18946, -0.13288], [0.18946, 0.13122], [-0.17654, -0.13288], [-0.17654, 0.13122]])
NOMINAL_Z = -0.22943


# ----------------------------------------------------------------------------- reference QP
def _rot(roll, pitch):
    cr, sr, cp, sp_ = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp_], [0, 1, 0], [-sp_, 0, cp]])
    return ry @ rx


def _cross(r):
    return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])


def _rodrigues(phi):
    """Rotation matrix of the rotation vector phi."""
    angle = np.linalg.norm(phi)
    k = _cross(phi / angle) if angle > 0 else np.zeros((3, 3))
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def reference_qp(rpy, v, w, feet, sched, v_des, yaw_rate, h_des, height=None, mass=M, inertia=None, mu=MU):
    """One env's QP over all 12H forces: returns (P, q, A, l, u) for OSQP (1/2 x'Px + q'x)."""
    inertia = BODY.inertia if inertia is None else inertia
    mu = np.broadcast_to(np.asarray(mu, float), (4,))
    roll, pitch = rpy[0], rpy[1]
    rot = _rot(roll, pitch)
    r = (rot @ feet.T).T
    if height is None:
        height = -np.mean(r[sched[0], 2])
    i_inv = np.linalg.inv(rot @ inertia @ rot.T)
    a = np.zeros((13, 13))
    a[0:3, 6:9] = [[1 / np.cos(pitch), 0, 0], [0, 1, 0], [np.tan(pitch), 0, 1]]
    a[3:6, 9:12] = np.eye(3)
    a[11, 12] = 1
    b = np.zeros((13, 12))
    for leg in range(4):
        b[6:9, 3 * leg : 3 * leg + 3] = i_inv @ _cross(r[leg])
        b[9:12, 3 * leg : 3 * leg + 3] = np.eye(3) / mass
    big = np.zeros((25, 25))
    big[:13, :13] = a * DT
    big[:13, 13:] = b * DT
    e = scipy.linalg.expm(big)
    ad, bd = e[:13, :13], e[:13, 13:]

    x0 = np.array([roll, pitch, 0, 0, 0, height, *w, *v, -G])
    xref = np.zeros((H, 13))
    for k in range(H):
        t = (k + 1) * DT
        xref[k] = [0, 0, yaw_rate * t, v_des[0] * t, v_des[1] * t, h_des, 0, 0, yaw_rate, v_des[0], v_des[1], 0, -G]
    aqp = np.zeros((13 * H, 13))
    bqp = np.zeros((13 * H, 12 * H))
    for k in range(H):
        aqp[13 * k : 13 * k + 13] = np.linalg.matrix_power(ad, k + 1)
        for j in range(k + 1):
            bqp[13 * k : 13 * k + 13, 12 * j : 12 * j + 12] = np.linalg.matrix_power(ad, k - j) @ bd
    qd = np.tile(Q, H)
    # einsum, not BLAS: multithreaded gemm crawls on a busy test machine
    p = 2 * np.einsum("ki,k,kj->ij", bqp, qd, bqp) + ALPHA * np.eye(12 * H)
    q = 2 * np.einsum("ki,k->i", bqp, qd * (aqp @ x0 - xref.ravel()))

    rows, lo, hi = [], [], []

    def add(coeffs, lower, upper):
        row = np.zeros(12 * H)
        for idx, val in coeffs:
            row[idx] = val
        rows.append(row)
        lo.append(lower)
        hi.append(upper)

    for k in range(H):
        for leg in range(4):
            col = 12 * k + 3 * leg
            if sched[k, leg]:
                for sx, ax in ((1, 0), (-1, 0), (1, 1), (-1, 1)):  # mu fz -+ f_xy >= 0
                    add([(col + ax, -sx), (col + 2, mu[leg])], 0.0, np.inf)
                add([(col + 2, 1.0)], 0.1 * mass * G, 10 * mass * G)
            else:  # swing: all three components pinned to zero
                for ax in range(3):
                    add([(col + ax, 1.0)], 0.0, 0.0)
    return p, q, np.array(rows), np.array(lo), np.array(hi)


def osqp_solve(p, q, a, lo, hi):
    """Tight OSQP solve, polished (exact on the detected active set); asserts that polishing
    succeeded and that the KKT residuals of its solution are small. Returns x."""
    import osqp

    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(p)), q, sp.csc_matrix(a), lo, np.minimum(hi, 1e20),
        eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polishing=True, verbose=False,
        polish_refine_iter=10,
    )
    res = solver.solve(raise_error=False)
    x, y = res.x, res.y
    assert res.info.status_val == 1, res.info.status
    assert res.info.status_polish == 1, "OSQP polishing failed"
    # KKT: stationarity, primal feasibility, dual sign consistency, complementarity
    scale = max(1.0, np.abs(q).max())
    assert np.abs(p @ x + q + a.T @ y).max() <= 1e-6 * scale
    ax = a @ x
    assert np.all(ax >= lo - 1e-6) and np.all(ax <= hi + 1e-6)
    assert np.all(y[ax > lo + 1e-5] >= -1e-7) and np.all(y[ax < hi - 1e-5] <= 1e-7)
    assert np.abs(np.minimum(y, 0) * np.minimum(ax - lo, 1e6)).max() <= 1e-5
    assert np.abs(np.maximum(y, 0) * np.minimum(hi - ax, 1e6)).max() <= 1e-5
    return x


# ----------------------------------------------------------------------------- random states
def random_states(rng, n, legs):
    """Plausible trotting/standing states. legs: 2 (a diagonal pair) or 4."""
    rpy = np.c_[rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(-3, 3, n)]
    v = np.c_[rng.uniform(-0.6, 0.6, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n)]
    w = rng.uniform(-0.5, 0.5, (n, 3))
    h = rng.uniform(0.18, 0.28, n)
    feet = np.zeros((n, 4, 3))
    feet[:, :, :2] = HIP_XY + rng.uniform(-0.06, 0.06, (n, 4, 2))
    feet[:, :, 2] = -h[:, None] + rng.uniform(-0.03, 0.03, (n, 4))
    contacts = np.ones((n, 4), bool)
    if legs == 2:
        pair = rng.integers(0, 2, n)
        contacts[pair == 0] = [True, False, False, True]
        contacts[pair == 1] = [False, True, True, False]
    v_des = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-0.2, 0.2, n)]
    yaw_rate = rng.uniform(-np.pi / 4, np.pi / 4, n)
    h_des = rng.uniform(0.2, 0.26, n)
    return rpy, v, w, feet, contacts, v_des, yaw_rate, h_des


def trot_schedule(rng, n):
    """Predicted contacts of a trot (t_stance 0.2 s, r_swing 0.4) from random phases. (N, H, 4)."""
    t_step = 0.2 / 0.6
    theta = np.array([0.9, 0.4, 0.4, 0.9])
    t0 = rng.uniform(0, t_step, n)
    t = t0[:, None] + DT * np.arange(H)[None, :]
    phi = (theta[None, None, :] + t[:, :, None] / t_step) % 1.0
    return phi > 0.4


def _rel_err(f, ref):
    return np.abs(f - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))


def _reference_forces(args, sched):
    rpy, v, w, feet, _, v_des, yaw_rate, h_des = args
    out = np.zeros((rpy.shape[0], 4, 3))
    for i in range(rpy.shape[0]):
        x = osqp_solve(*reference_qp(rpy[i], v[i], w[i], feet[i], sched[i], v_des[i], yaw_rate[i], h_des[i]))
        out[i] = x[:12].reshape(4, 3)
    return out


# ----------------------------------------------------------------------------- tests
def test_a1_rigid_body_from_mujoco():
    import mujoco

    mass, inertia, com = a1_rigid_body()
    assert mass == pytest.approx(12.453, abs=1e-9)
    assert np.allclose(inertia, inertia.T) and np.all(np.linalg.eigvalsh(inertia) > 0)
    assert a1_rigid_body() is a1_rigid_body()  # cached
    # independent path: MuJoCo's composite rigid-body inertia of the tree (about its CoM)
    model = mujoco.MjModel.from_xml_path(str(A1_XML))
    data = mujoco.MjData(model)
    data.qpos[7:19] = np.tile([0.0, 0.9, -1.8], 4)
    mujoco.mj_forward(model, data)
    t = model.body("trunk").id
    crb = data.crb[t]
    ref = np.array([[crb[0], crb[3], crb[4]], [crb[3], crb[1], crb[5]], [crb[4], crb[5], crb[2]]])
    assert np.allclose(inertia, ref, atol=1e-9)
    assert crb[9] == pytest.approx(mass)
    assert np.allclose(com, data.subtree_com[t] - data.xpos[t], atol=1e-12)
    feet = np.array([data.site_xpos[model.site(f"{leg}_foot").id] for leg in ("FR", "FL", "RR", "RL")])
    feet = feet - data.subtree_com[t]
    assert np.allclose(feet[:, :2], HIP_XY, atol=1e-4) and np.allclose(feet[:, 2], NOMINAL_Z, atol=1e-4)


def test_discretisation_is_exact_zoh():
    rng = np.random.default_rng(3)
    rpy, v, w, feet, *_ = random_states(rng, 5, 4)
    rot = srb.rot_roll_pitch(rpy[:, 0], rpy[:, 1])
    feet_yaw = np.einsum("nij,nlj->nli", rot, feet)
    a, b = srb.continuous_model(rpy[:, 1], feet_yaw, np.full(5, M), rot @ BODY.inertia @ np.swapaxes(rot, 1, 2))
    ad, bd = srb.discretise(a, b, DT)
    for i in range(5):
        big = np.zeros((25, 25))
        big[:13, :13], big[:13, 13:] = a[i] * DT, b[i] * DT
        e = scipy.linalg.expm(big)
        assert np.allclose(ad[i], e[:13, :13], atol=1e-13) and np.allclose(bd[i], e[:13, 13:], atol=1e-13)
        assert not np.any(ad[i][~srb.ad_pattern()])  # the sparse form's fixed pattern covers Ad


@pytest.mark.parametrize("legs", [2, 4])
def test_matches_independent_qp(legs):
    rng = np.random.default_rng(legs)
    n = 200
    args = random_states(rng, n, legs)
    sched = np.repeat(args[4][:, None, :], H, axis=1)
    ref = _reference_forces(args, sched)
    for form in ("auto", "dense", "sparse"):
        f = stance_forces(*args, config=ConvexMPCConfig(form=form))
        err = _rel_err(f, ref)
        assert err.max() <= 1e-4, f"{form}: worst relative error {err.max():.2e}"


def test_contacts_horizon_matches_independent_qp():
    rng = np.random.default_rng(7)
    n = 40
    args = list(random_states(rng, n, 4))
    sched = trot_schedule(rng, n)
    sched[sched[:, 0].sum(axis=1) == 0, 0, 0] = True  # at least one stance leg now
    args[4] = sched[:, 0]
    ref = _reference_forces(args, sched)
    for form in ("dense", "sparse"):
        f = stance_forces(*args, contacts_horizon=sched, config=ConvexMPCConfig(form=form))
        assert _rel_err(f, ref).max() <= 1e-4, form
    # the horizon matters: holding today's contacts gives a different answer for some envs
    f_hold = stance_forces(*args)
    assert _rel_err(f_hold, ref).max() > 1e-3


def _standing_inputs(n=1, height=-NOMINAL_Z):
    feet = np.zeros((n, 4, 3))
    feet[:, :, :2] = HIP_XY
    feet[:, :, 2] = -height
    z3 = np.zeros((n, 3))
    return z3, z3, z3, feet, np.ones((n, 4), bool), np.zeros((n, 2)), np.zeros(n), np.full(n, -NOMINAL_Z)


def test_standing_robot_carries_its_weight():
    # (1) model check: without the force regularisation pulling late forces down, the first-step
    # forces of a robot at rest at the desired height are its weight.
    cfg = ConvexMPCConfig(force_weight=1e-9)
    f = stance_forces(*_standing_inputs(), config=cfg)[0]
    assert f[:, 2].sum() == pytest.approx(M * G, rel=0.01)
    assert np.abs(f[:, :2].sum(axis=0)).max() < 0.01 * M * G

    # (2) closed loop with the default MPC: rigid body on four fixed feet, MPC at 40 Hz, 1 kHz
    # integration. It settles at rest, level, near the desired height, carrying its weight.
    p = np.array([0.0, 0.0, -NOMINAL_Z])
    rot = np.eye(3)
    v = np.zeros(3)
    w = np.zeros(3)
    feet_w = np.c_[HIP_XY, np.zeros(4)]
    inertia = BODY.inertia
    for _ in range(120):  # 3 s
        feet_b = (feet_w - p) @ rot  # trunk axes
        rpy = np.array([np.arctan2(rot[2, 1], rot[2, 2]), -np.arcsin(rot[2, 0]), 0.0])
        f = stance_forces(rpy[None], v[None], w[None], feet_b[None], np.ones((1, 4), bool),
                          np.zeros((1, 2)), np.zeros(1), np.full(1, -NOMINAL_Z), height=np.array([p[2]]))[0]
        for _ in range(25):
            r = feet_w - p
            i_w = rot @ inertia @ rot.T
            v = v + 1e-3 * (f.sum(axis=0) / M - np.array([0, 0, G]))
            w = w + 1e-3 * np.linalg.solve(i_w, np.cross(r, f).sum(axis=0) - np.cross(w, i_w @ w))
            p = p + 1e-3 * v
            rot = _rodrigues(w * 1e-3) @ rot
    assert np.abs(v).max() < 1e-3 and np.abs(w).max() < 1e-2
    assert f[:, 2].sum() == pytest.approx(M * G, rel=0.01)
    assert abs(p[2] + NOMINAL_Z) < 0.02  # settles within 2 cm of the desired height
    assert np.degrees(np.abs(rpy[:2])).max() < 1.0


def test_swing_zero_friction_and_bounds():
    rng = np.random.default_rng(11)
    n = 300
    rpy, v, w, feet, _, v_des, yaw_rate, h_des = random_states(rng, n, 4)
    contacts = rng.random((n, 4)) < 0.6
    contacts[contacts.sum(axis=1) == 0, rng.integers(0, 4)] = True
    mu = rng.uniform(0.3, 0.8, (n, 4))
    mass = rng.uniform(11.0, 14.0, n)
    for form in ("dense", "sparse"):
        f = stance_forces(rpy, v, w, feet, contacts, v_des, yaw_rate, h_des, friction=mu, mass=mass,
                          config=ConvexMPCConfig(form=form))
        assert np.all(f[~contacts] == 0.0)  # exactly zero
        fz = f[..., 2]
        tol = 1e-6 * mass[:, None] * G
        assert np.all(np.abs(f[..., 0])[contacts] <= (mu * fz + tol)[contacts])
        assert np.all(np.abs(f[..., 1])[contacts] <= (mu * fz + tol)[contacts])
        assert np.all((fz >= 0.1 * mass[:, None] * G - tol)[contacts])
        assert np.all((fz <= 10 * mass[:, None] * G + tol)[contacts])
    # no stance leg at all: zero forces, no solve
    f = stance_forces(rpy[:3], v[:3], w[:3], feet[:3], np.zeros((3, 4), bool), v_des[:3], yaw_rate[:3], h_des[:3])
    assert np.all(f == 0.0)


def test_solvers_are_reused():
    mpc_qp.SLOTS.clear()
    rng = np.random.default_rng(5)
    for legs in (2, 4, 2, 4):
        stance_forces(*random_states(rng, 20, legs))
    assert len(mpc_qp.SLOTS) == 2  # one solver per problem shape
    slot = mpc_qp.get_slot("dense", mpc_qp.Schedule(np.tile([True, False, False, True], (H, 1))),
                           2 * Q, ALPHA, PIQPSettings())
    assert slot is mpc_qp.get_slot("dense", mpc_qp.Schedule(np.tile([False, True, True, False], (H, 1))),
                                   2 * Q, ALPHA, PIQPSettings())


def test_overrides_are_used():
    rng = np.random.default_rng(2)
    args = random_states(rng, 4, 4)
    f0 = stance_forces(*args)
    f_m = stance_forces(*args, mass=2 * M)
    assert f_m[..., 2].sum() > 1.3 * f0[..., 2].sum()
    f_i = stance_forces(*args, inertia=3 * np.asarray(BODY.inertia))
    assert not np.allclose(f_i, f0)
    f_h = stance_forces(*args, height=args[7] - 0.03)  # 3 cm low: push harder
    assert f_h[..., 2].sum() > f0[..., 2].sum()


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(rpy=np.zeros((3, 2))), r"rpy must have shape \(N, 3\)"),
        (dict(v=np.zeros((2, 3))), r"v must have shape \(3, 3\)"),
        (dict(w=np.zeros(3)), r"w must have shape \(3, 3\)"),
        (dict(feet=np.zeros((3, 3))), r"feet must have shape \(3, 4, 3\)"),
        (dict(contacts=np.ones((3, 3), bool)), r"contacts must have shape \(3, 4\)"),
        (dict(contacts=np.full((3, 4), 0.5)), r"contacts must be boolean"),
        (dict(v_des=np.zeros((3, 3))), r"v_des must have shape \(3, 2\)"),
        (dict(yaw_rate_des=np.zeros(2)), r"yaw_rate_des must be a scalar or have shape \(3,\)"),
        (dict(height_des=np.zeros((3, 1))), r"height_des must be a scalar or have shape \(3,\)"),
        (dict(height=np.zeros(4)), r"height must be a scalar or have shape \(3,\)"),
        (dict(mass=np.ones(2)), r"mass must be a scalar or have shape \(3,\)"),
        (dict(mass=-1.0), r"mass must be positive"),
        (dict(inertia=np.eye(4)), r"inertia must have shape \(3, 3\) or \(3, 3, 3\)"),
        (dict(inertia=-np.eye(3)), r"inertia must be symmetric positive definite"),
        (dict(friction=np.ones(3)), r"friction must be a scalar or have shape \(4,\) or \(3, 4\)"),
        (dict(friction=0.0), r"friction must be positive"),
        (dict(contacts_horizon=np.ones((3, 4), bool)), r"contacts_horizon must have shape \(3, 10, 4\)"),
        (dict(v=np.full((3, 3), np.nan)), r"v has non-finite entries"),
        (dict(config=ConvexMPCConfig(form="qr")), r"config.form must be"),
    ],
)
def test_bad_inputs_raise(change, match):
    rng = np.random.default_rng(0)
    rpy, v, w, feet, contacts, v_des, yaw_rate, h_des = random_states(rng, 3, 4)
    kw = dict(rpy=rpy, v=v, w=w, feet=feet, contacts=contacts, v_des=v_des, yaw_rate_des=yaw_rate,
              height_des=h_des)
    kw.update(change)
    with pytest.raises(ValueError, match=match):
        stance_forces(**kw)
