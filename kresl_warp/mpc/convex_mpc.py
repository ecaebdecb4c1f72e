"""Convex MPC stance forces (paper Fig. 1, "MPC expert"): batched, numpy in and out.

:func:`stance_forces` lumps the robot into one rigid body (:mod:`kresl_warp.mpc.srb`), predicts
``horizon`` steps of ``dt`` ahead under a contact schedule, and returns the first-step ground
reaction forces of the QP in :mod:`kresl_warp.mpc.qp` (PIQP, condensed or sparse form). Defaults
follow the A1 MPC of google-research/motion_imitation: horizon 10 x 0.025 s, state weights
(5, 5, 0.2, 0, 0, 10, 0, 0, 1, 1, 1, 0, 0), force regularisation 1e-5, friction pyramid
mu = 0.45, stance normal force in [0.1 mg, 10 mg]. Mass and inertia are our A1 model's
(:func:`kresl_warp.mpc.rigid_body.a1_rigid_body`).

Runs on the CPU: model building and condensing are vectorised over envs; the QP solves loop
over envs in Python, one cached PIQP solver per problem shape. Multi-process workers should run
with ``OPENBLAS_NUM_THREADS=1``.

Behaviour worth knowing: the force regularisation makes the plan lean on early forces (late
forces barely move the weighted states inside the 0.25 s horizon), so a robot at rest exactly at
``height_des`` gets ~1.19 m g in the first step; in closed loop it settles ~11 mm above
``height_des`` where the forces equal its weight (tests/test_mpc_qp.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import piqp

from kresl_warp.config import NUM_LEGS
from kresl_warp.mpc import qp as _qp
from kresl_warp.mpc import srb
from kresl_warp.mpc.rigid_body import a1_rigid_body


@dataclass(frozen=True)
class ConvexMPCConfig:
    """Convex-MPC parameters (motion_imitation's A1 MPC)."""

    horizon: int = 10
    """Prediction steps."""
    dt: float = 0.025
    """Prediction step [s]."""
    weights: tuple[float, ...] = (5.0, 5.0, 0.2, 0.0, 0.0, 10.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0)
    """Diagonal of Q over the state (roll, pitch, yaw, p, w, v, -g). The cost is
    ``sum_k (x_k - r_k)^T Q (x_k - r_k) + alpha/2 |u|^2``, i.e. the condensed Hessian is
    ``2 Gamma^T Q Gamma + alpha I`` exactly as in motion_imitation's ``mpc_osqp.cc``."""
    force_weight: float = 1e-5
    """Force regularisation alpha (added to the Hessian diagonal)."""
    fz_min: float = 0.1
    """Stance normal-force lower bound, in units of m g."""
    fz_max: float = 10.0
    """Stance normal-force upper bound, in units of m g."""
    gravity: float = 9.81
    """[m/s^2], as in the simulator."""
    form: str = "auto"
    """QP form: "dense" (condensed), "sparse", or "auto" (the faster one for the problem size)."""
    dense_max_forces: int = 16
    """"auto" uses the dense form up to this many stance (step, leg) forces over the horizon, the
    sparse form above. Measured (benchmarks/bench_mpc_qp.py, one core): dense is faster for one
    leg over the horizon (10 forces: 0.33 vs 0.64 ms) and 15 forces (0.50 vs 0.81 ms), sparse from
    two legs on (20: 0.54-0.59 vs 0.64-0.68 ms; 40: 0.9-1.0 vs 2.6 ms)."""
    piqp: _qp.PIQPSettings = field(default_factory=_qp.PIQPSettings)
    """Solver tolerances."""


DEFAULT_CONFIG = ConvexMPCConfig()

_CHUNK = 256  # envs per vectorised model-building chunk (bounds temporary memory)


def _fail(msg: str):
    raise ValueError(f"stance_forces: {msg}")


def _array(name: str, x, tail: tuple[int, ...], n: int | None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    want = ("N",) + tail if n is None else (n,) + tail
    if a.ndim != len(tail) + 1 or a.shape[1:] != tail or (n is not None and a.shape[0] != n):
        _fail(f"{name} must have shape ({', '.join(map(str, want))}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        _fail(f"{name} has non-finite entries")
    return a


def _per_env(name: str, x, n: int, positive: bool = False) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    elif a.shape != (n,):
        _fail(f"{name} must be a scalar or have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        _fail(f"{name} has non-finite entries")
    if positive and np.any(a <= 0):
        _fail(f"{name} must be positive")
    return a


def _bool(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != shape:
        _fail(f"{name} must have shape ({', '.join(map(str, shape))}), got {a.shape}")
    if a.dtype != bool:
        if not np.all((a == 0) | (a == 1)):
            _fail(f"{name} must be boolean (or 0/1)")
        a = a.astype(bool)
    return a


def stance_forces(
    rpy,
    v,
    w,
    feet,
    contacts,
    v_des,
    yaw_rate_des,
    height_des,
    *,
    height=None,
    mass=None,
    inertia=None,
    friction=0.45,
    contacts_horizon=None,
    config: ConvexMPCConfig | None = None,
) -> np.ndarray:
    """First-step ground reaction forces of the convex MPC, one QP per env.

    All vectors are in the yaw-aligned frame (world axes turned by the current yaw) unless noted.

    Args:
        rpy: roll, pitch, yaw [rad]; yaw is ignored (taken as 0). Shape (N, 3).
        v: CoM linear velocity [m/s]. Shape (N, 3).
        w: angular velocity [rad/s]. Shape (N, 3).
        feet: foot centres relative to the CoM, trunk axes [m]. Shape (N, 4, 3), legs FR, FL, RR, RL.
        contacts: stance flags now. Shape (N, 4), bool.
        v_des: desired planar velocity [m/s]. Shape (N, 2).
        yaw_rate_des: desired yaw rate [rad/s]. Shape (N,) or scalar.
        height_des: desired CoM height [m]. Shape (N,) or scalar.
        height: current CoM height [m]; default minus the mean stance-foot z (yaw-aligned frame).
        mass: [kg], scalar or (N,); default our A1 model's.
        inertia: about the CoM, trunk axes [kg m^2], (3, 3) or (N, 3, 3); default our A1 model's.
        friction: friction coefficient, scalar, (4,) or (N, 4).
        contacts_horizon: predicted stance flags at steps 0..H-1, shape (N, H, 4); step 0 is
            replaced by ``contacts``. Default: ``contacts`` held over the whole horizon.
        config: MPC parameters; default :class:`ConvexMPCConfig()`.
    Returns:
        First-step forces the ground applies to the feet [N], yaw-aligned frame; f_z > 0 in stance,
        exactly 0 for swing legs. Shape (N, 4, 3).
    Raises:
        ValueError: on a bad shape or value. RuntimeError: if PIQP fails in both forms.
    """
    cfg = DEFAULT_CONFIG if config is None else config
    rpy = _array("rpy", rpy, (3,), None)
    n = rpy.shape[0]
    v = _array("v", v, (3,), n)
    w = _array("w", w, (3,), n)
    feet = _array("feet", feet, (NUM_LEGS, 3), n)
    contacts = _bool("contacts", contacts, (n, NUM_LEGS))
    v_des = _array("v_des", v_des, (2,), n)
    yaw_rate_des = _per_env("yaw_rate_des", yaw_rate_des, n)
    height_des = _per_env("height_des", height_des, n)
    h = cfg.horizon
    if contacts_horizon is None:
        sched = np.repeat(contacts[:, None, :], h, axis=1)
    else:
        sched = _bool("contacts_horizon", contacts_horizon, (n, h, NUM_LEGS)).copy()
        sched[:, 0] = contacts

    body = a1_rigid_body()
    mass = _per_env("mass", body.mass if mass is None else mass, n, positive=True)
    if inertia is None:
        inertia = np.broadcast_to(body.inertia, (n, 3, 3))
    else:
        inertia = np.asarray(inertia, dtype=np.float64)
        if inertia.shape == (3, 3):
            inertia = np.broadcast_to(inertia, (n, 3, 3))
        elif inertia.shape != (n, 3, 3):
            _fail(f"inertia must have shape (3, 3) or ({n}, 3, 3), got {inertia.shape}")
        if not np.all(np.isfinite(inertia)):
            _fail("inertia has non-finite entries")
        if not np.allclose(inertia, np.swapaxes(inertia, -1, -2)) or np.any(np.linalg.eigvalsh(inertia) <= 0):
            _fail("inertia must be symmetric positive definite")
    mu = np.asarray(friction, dtype=np.float64)
    if mu.shape not in ((), (NUM_LEGS,), (n, NUM_LEGS)):
        _fail(f"friction must be a scalar or have shape (4,) or ({n}, 4), got {mu.shape}")
    mu = np.broadcast_to(mu, (n, NUM_LEGS))
    if not np.all(np.isfinite(mu)) or np.any(mu <= 0):
        _fail("friction must be positive and finite")
    if height is not None:
        height = _per_env("height", height, n)
    if cfg.form not in ("auto", "dense", "sparse"):
        _fail(f"config.form must be 'auto', 'dense' or 'sparse', got {cfg.form!r}")

    out = np.zeros((n, NUM_LEGS, 3))
    for s in range(0, n, _CHUNK):
        e = min(n, s + _CHUNK)
        hgt = None if height is None else height[s:e]
        out[s:e] = _solve_chunk(
            cfg, rpy[s:e], v[s:e], w[s:e], feet[s:e], sched[s:e], v_des[s:e], yaw_rate_des[s:e],
            height_des[s:e], hgt, mass[s:e], inertia[s:e], mu[s:e],
        )
    return out


def _solve_chunk(cfg, rpy, v, w, feet, sched, v_des, yaw_rate_des, height_des, height, mass, inertia, mu):
    n = rpy.shape[0]
    hz, dt, g = cfg.horizon, cfg.dt, cfg.gravity
    q = np.asarray(cfg.weights, dtype=np.float64)
    if q.shape != (srb.STATE_DIM,) or np.any(q < 0):
        _fail(f"config.weights must be {srb.STATE_DIM} non-negative numbers, got {cfg.weights}")
    # cost sum (x - r)^T Q (x - r) + alpha/2 |u|^2: Hessian 2 Gamma^T Q Gamma + alpha I (motion_imitation)
    weights = 2.0 * q

    rot = srb.rot_roll_pitch(rpy[:, 0], rpy[:, 1])
    feet_yaw = np.einsum("nij,nlj->nli", rot, feet)
    inertia_yaw = rot @ inertia @ np.swapaxes(rot, -1, -2)
    if height is None:
        c0 = sched[:, 0].astype(float)
        none = c0.sum(axis=1) == 0
        c0[none] = 1.0  # no stance leg: use all feet (the forces are zero anyway)
        height = -(feet_yaw[:, :, 2] * c0).sum(axis=1) / c0.sum(axis=1)
    a, b = srb.continuous_model(rpy[:, 1], feet_yaw, mass, inertia_yaw)
    ad, bd = srb.discretise(a, b, dt)
    x0 = srb.initial_state(rpy[:, 0], rpy[:, 1], height, w, v, g)
    ref = srb.reference(v_des, yaw_rate_des, height_des, hz, dt, g)
    fz_lo = cfg.fz_min * mass * g
    fz_hi = cfg.fz_max * mass * g

    out = np.zeros((n, NUM_LEGS, 3))
    apow = mpow = None
    for key, idx in _groups(sched):
        sc = _qp.Schedule(key)
        k0 = sc.first_legs.size
        if k0 == 0:
            continue  # nothing in stance now: zero forces
        form = cfg.form
        if form == "auto":
            form = "dense" if sc.num_forces <= cfg.dense_max_forces else "sparse"
        slot = _qp.get_slot(form, sc, weights, cfg.force_weight, cfg.piqp)
        mu_cols = mu[idx][:, sc.col_leg]
        if form == "dense":
            if apow is None:
                apow, mpow = _powers(ad, bd, hz)
            p, c = _qp.condense(apow[idx], mpow[idx], x0[idx], ref[idx], weights, cfg.force_weight, sc)
        for j, env in enumerate(idx):
            if form == "dense":
                x, status = slot.solve(p[j], c[j], mu_cols[j], fz_lo[env], fz_hi[env])
            else:
                x, status = slot.solve(ad[env], bd[env], x0[env], ref[env], sc.col_leg, mu_cols[j],
                                       fz_lo[env], fz_hi[env])
            if status != piqp.PIQP_SOLVED:
                x = _retry(cfg, form, sc, weights, ad[env], bd[env], x0[env], ref[env], mu_cols[j],
                           fz_lo[env], fz_hi[env], status)
            out[env, sc.first_legs] = x[: 3 * k0].reshape(k0, 3)
    return out


def _groups(sched: np.ndarray):
    """Yield (schedule (H, 4), env indices) for each distinct contact schedule in the chunk."""
    n = sched.shape[0]
    flat = sched.reshape(n, -1)
    if n == 1:
        yield sched[0], np.zeros(1, dtype=np.int64)
        return
    if flat.shape[1] <= 62:
        codes = flat.astype(np.int64) @ (np.int64(1) << np.arange(flat.shape[1], dtype=np.int64))
        _, first, inverse = np.unique(codes, return_index=True, return_inverse=True)
    else:
        _, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(first.size + 1))
    for gi, f in enumerate(first):
        yield sched[f], order[bounds[gi] : bounds[gi + 1]]


def _powers(ad: np.ndarray, bd: np.ndarray, hz: int) -> tuple[np.ndarray, np.ndarray]:
    """``Ad^k`` for k = 1..H and ``Ad^k Bd`` for k = 0..H-1. Shapes (N, H, 13, 13), (N, H, 13, 12)."""
    n = ad.shape[0]
    apow = np.empty((n, hz, srb.STATE_DIM, srb.STATE_DIM))
    mpow = np.empty((n, hz, srb.STATE_DIM, srb.FORCE_DIM))
    apow[:, 0] = ad
    mpow[:, 0] = bd
    for k in range(1, hz):
        apow[:, k] = apow[:, k - 1] @ ad
        mpow[:, k] = ad @ mpow[:, k - 1]
    return apow, mpow


def _retry(cfg, form, sc, weights, ad, bd, x0, ref, mu_cols, fz_lo, fz_hi, status):
    """PIQP did not converge: solve the same QP in the other form with a fresh solver."""
    other = "sparse" if form == "dense" else "dense"
    if other == "dense":
        slot = _qp.DenseSlot(sc.num_forces, cfg.piqp)
        apow, mpow = _powers(ad[None], bd[None], cfg.horizon)
        p, c = _qp.condense(apow, mpow, x0[None], ref[None], weights, cfg.force_weight, sc)
        x, status2 = slot.solve(p[0], c[0], mu_cols, fz_lo, fz_hi)
    else:
        slot = _qp.SparseSlot(tuple(int(k) for k in sc.counts), weights, cfg.force_weight, cfg.piqp)
        x, status2 = slot.solve(ad, bd, x0, ref, sc.col_leg, mu_cols, fz_lo, fz_hi)
    if status2 != piqp.PIQP_SOLVED:
        raise RuntimeError(f"stance_forces: PIQP failed ({form}: {status}, {other}: {status2})")
    return x
