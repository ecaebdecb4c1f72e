"""The A1 as one rigid body: mass, composite inertia and CoM at the nominal stand.

The convex MPC lumps the whole robot into a single rigid body. Its mass and inertia are read from
our own model file (``kresl_warp/assets/a1.xml``) with MuJoCo's C library, at the nominal stand
``q = (0, 0.9, -1.8)`` per leg with the trunk level: ``mj_forward`` places every link, then the
link inertias are summed about the whole-body CoM (parallel-axis theorem) and expressed in trunk
axes. Nothing is typed in by hand.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import numpy as np

from kresl_warp.config import NUM_LEGS, STAND_Q

A1_XML = Path(__file__).resolve().parent.parent / "assets" / "a1.xml"
"""The model file the numbers come from."""


class RigidBody(NamedTuple):
    """Single-rigid-body parameters (read-only arrays); unpacks as ``mass, inertia, com``."""

    mass: float
    """Total mass [kg]."""
    inertia: np.ndarray
    """Composite inertia about the whole-body CoM, trunk axes [kg m^2]. Shape (3, 3)."""
    com: np.ndarray
    """Whole-body CoM relative to the trunk frame origin, trunk axes [m]. Shape (3,)."""


@functools.lru_cache(maxsize=None)
def _a1_rigid_body(xml: str, stand_q: tuple[float, float, float]) -> RigidBody:
    import mujoco

    model = mujoco.MjModel.from_xml_path(xml)
    data = mujoco.MjData(model)
    trunk = model.body("trunk").id
    if model.jnt_type[model.body_jntadr[trunk]] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError(f"{xml}: the trunk must carry the free joint")
    # Free joint at the origin, identity orientation; legs at the nominal stand.
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    data.qpos[7 : 7 + 3 * NUM_LEGS] = np.tile(stand_q, NUM_LEGS)
    mujoco.mj_forward(model, data)

    com = data.subtree_com[trunk].copy()
    inertia = np.zeros((3, 3))
    mass = 0.0
    for b in range(model.nbody):
        if b == 0 or model.body_rootid[b] != trunk:
            continue
        m = float(model.body_mass[b])
        rot = data.ximat[b].reshape(3, 3)  # principal inertia frame -> world
        d = data.xipos[b] - com
        inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T + m * (d @ d * np.eye(3) - np.outer(d, d))
        mass += m

    r_trunk = data.xmat[trunk].reshape(3, 3)  # trunk -> world (identity here, kept for clarity)
    inertia_trunk = r_trunk.T @ inertia @ r_trunk
    inertia_trunk = 0.5 * (inertia_trunk + inertia_trunk.T)
    com_trunk = r_trunk.T @ (com - data.xpos[trunk])
    inertia_trunk.setflags(write=False)
    com_trunk.setflags(write=False)
    return RigidBody(mass=mass, inertia=inertia_trunk, com=com_trunk)


def a1_rigid_body() -> RigidBody:
    """Mass [kg], inertia (3, 3) about the CoM in trunk axes [kg m^2] and CoM offset (3,) in the
    trunk frame [m] of our A1 model at the nominal stand. Computed once per process and cached;
    the arrays are read-only (copy them to modify)."""
    return _a1_rigid_body(str(A1_XML), tuple(float(x) for x in STAND_Q))
