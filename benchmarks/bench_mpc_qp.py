"""Convex-MPC QP throughput: solves/s of ``kresl_warp.mpc.stance_forces`` on one CPU core.

Shows: for 2 stance legs (trot pair), 4 stance legs (standing) and a trot contact schedule over
the horizon, the solve rate of the condensed (dense) and sparse QP forms and of "auto", the mean
PIQP iteration count, and the share of time spent inside PIQP's solve.
Success criteria: every solve converges; ~1 ms per solve or better for the faster form.
Runs: ``python benchmarks/bench_mpc_qp.py [--n 500] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from kresl_warp.mpc import ConvexMPCConfig, stance_forces  # noqa: E402
from kresl_warp.mpc import qp  # noqa: E402

HIP_XY = np.array([[0.18946, -0.13288], [0.18946, 0.13122], [-0.17654, -0.13288], [-0.17654, 0.13122]])


def random_states(rng: np.random.Generator, n: int, legs: int):
    """Plausible states; legs = 2 (diagonal pair), 4 (all) or 0 (trot schedule over the horizon)."""
    rpy = np.c_[rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(-3, 3, n)]
    v = np.c_[rng.uniform(-0.6, 0.6, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n)]
    w = rng.uniform(-0.5, 0.5, (n, 3))
    h = rng.uniform(0.18, 0.28, n)
    feet = np.zeros((n, 4, 3))
    feet[:, :, :2] = HIP_XY + rng.uniform(-0.06, 0.06, (n, 4, 2))
    feet[:, :, 2] = -h[:, None] + rng.uniform(-0.03, 0.03, (n, 4))
    contacts = np.ones((n, 4), bool)
    sched = None
    if legs == 2:
        pair = rng.integers(0, 2, n)
        contacts[pair == 0] = [True, False, False, True]
        contacts[pair == 1] = [False, True, True, False]
    elif legs == 0:  # trot, t_stance 0.2 s, r_swing 0.4, random phase
        t_step = 0.2 / 0.6
        t = rng.uniform(0, t_step, n)[:, None] + 0.025 * np.arange(10)[None, :]
        sched = ((np.array([0.9, 0.4, 0.4, 0.9])[None, None] + t[:, :, None] / t_step) % 1.0) > 0.4
        contacts = sched[:, 0]
    v_des = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-0.2, 0.2, n)]
    yaw_rate = rng.uniform(-np.pi / 4, np.pi / 4, n)
    h_des = rng.uniform(0.2, 0.26, n)
    return (rpy, v, w, feet, contacts, v_des, yaw_rate, h_des), sched


class _Probe:
    """Counts PIQP iterations and time inside ``solver.solve`` (wraps the slot classes)."""

    def __init__(self):
        self.iters: list[int] = []
        self.solve_s = 0.0
        self._orig = {}

    def __enter__(self):
        for cls in (qp.DenseSlot, qp.SparseSlot):
            self._orig[cls] = cls.solve

            def wrapped(slot, *a, _f=cls.solve, **k):
                slot.solver.settings.compute_timings = True
                x, status = _f(slot, *a, **k)
                info = slot.solver.result.info
                self.iters.append(info.iter)
                self.solve_s += info.run_time
                return x, status

            cls.solve = wrapped
        return self

    def __exit__(self, *exc):
        for cls, f in self._orig.items():
            cls.solve = f


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500, help="states per case")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats (best is reported)")
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    print(f"{'case':<22}{'form':<8}{'solves/s':>10}{'ms/solve':>10}{'iters':>7}{'in PIQP':>9}")
    for legs, name in ((2, "2 stance legs"), (4, "4 stance legs"), (0, "trot schedule")):
        inputs, sched = random_states(rng, args.n, legs)
        for form in ("dense", "sparse", "auto"):
            cfg = ConvexMPCConfig(form=form)
            stance_forces(*inputs, contacts_horizon=sched, config=cfg)  # set up the solvers
            best = np.inf
            for _ in range(args.repeats):
                with _Probe() as probe:
                    t = time.perf_counter()
                    stance_forces(*inputs, contacts_horizon=sched, config=cfg)
                    dt = time.perf_counter() - t
                if dt < best:
                    best, iters, inside = dt, np.mean(probe.iters), probe.solve_s / dt
            print(f"{name:<22}{form:<8}{args.n / best:>10.0f}{1e3 * best / args.n:>10.3f}{iters:>7.1f}{inside:>9.0%}")


if __name__ == "__main__":
    main()
