"""Where MuJoCo C spends one ``mj_step`` of the A1 on the training mix, per convex-collision
setting (issue #26): MuJoCo's own timers, averaged over the states of a residual-env rollout.

The states come from the residual env as training runs it (``tests/helpers.training_mix_rollout``:
the shipped kernel on the training mix with random residuals and pushes) under the ``mujoco-c``
engine. Each env's state and PD torques are then stepped ``--reps`` times from the same start on
one ``MjData`` per setting, so every setting integrates the same states.

    python benchmarks/c_collision_profile.py [--envs 64] [--steps 300] [--reps 20]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

TIMERS = ("mjTIMER_STEP", "mjTIMER_POS_COLLISION", "mjTIMER_COL_NARROW", "mjTIMER_CONSTRAINT")


def settings():
    """(label, function that sets up a copy of C's model) for each collision setting."""
    native = int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)

    def make(libccd: bool, tol: float | None = None, iters: int | None = None):
        def setup(m):
            m.opt.disableflags = (m.opt.disableflags | native) if libccd else (m.opt.disableflags & ~native)
            if tol is not None:
                m.opt.ccd_tolerance = tol
            if iters is not None:
                m.opt.ccd_iterations = iters
        return setup

    return [("native (GJK/EPA)", make(False)), ("libccd (MPR, the default)", make(True)),
            ("libccd, ccd_tolerance 1e-4", make(True, tol=1e-4)),
            ("libccd, ccd_iterations 10", make(True, iters=10)),
            ("libccd, tolerance 1e-4, iterations 10", make(True, tol=1e-4, iters=10))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300, help="control steps of the rollout that makes the states")
    ap.add_argument("--reps", type=int, default=20, help="mj_step calls per env state and setting")
    args = ap.parse_args()

    from helpers import training_mix_rollout

    from kresl_warp.config import SimConfig

    env, *_ = training_mix_rollout(SimConfig(num_envs=args.envs, engine="mujoco-c", seed=0), args.steps)
    eng = env.world.engine
    qpos, qvel, qfrc = eng._qpos.copy(), eng._qvel.copy(), eng._qfrc.copy()
    m0 = eng.mj_model
    hf = (m0.hfield_nrow[0], m0.hfield_ncol[0], 2 * m0.hfield_size[0][0] / (m0.hfield_ncol[0] - 1))
    print(f"{args.envs} env states after {args.steps} control steps on the training mix; heightfield "
          f"{hf[0]} x {hf[1]}, {100 * hf[2]:.1f} cm cells; per mj_step (us):")
    print(f"  {'setting':40s} {'step':>6s} {'collision':>9s} {'narrow':>7s} {'constraint':>10s} {'contacts':>8s}")
    for label, setup in settings():
        m = copy.copy(m0)
        setup(m)
        d = mujoco.MjData(m)
        ncon = []
        t0 = time.perf_counter()
        for i in range(args.envs):
            for _ in range(args.reps):
                d.qpos[:], d.qvel[:], d.qfrc_applied[:] = qpos[i], qvel[i], qfrc[i]
                mujoco.mj_step(m, d)
            ncon.append(d.ncon)
        wall = (time.perf_counter() - t0) / (args.envs * args.reps) * 1e6
        t = [d.timer[int(getattr(mujoco.mjtTimer, k))] for k in TIMERS]
        us = [x.duration / max(x.number, 1) * 1e6 for x in t]
        print(f"  {label:40s} {us[0]:6.1f} {us[1]:9.1f} {us[2]:7.1f} {us[3]:10.1f} {np.mean(ncon):8.1f}"
              f"   (wall {wall:.1f} us/step)")


if __name__ == "__main__":
    main()
