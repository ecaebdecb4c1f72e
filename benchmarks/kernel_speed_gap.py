"""Where kernel-base loses forward speed against the MPC, in three numbers per commanded vx:

1. *data*: how fast the MPC's stance feet sweep backwards in the trunk frame in the collected data
   (the labels the kernel is fitted to), binned by the logged vx command;
2. *kernel*: the same sweep in the kernel's own output over one gait cycle (open loop, no physics);
3. *closed loop*: the trunk's realised forward speed and the stance feet's actual sweep (FK of the
   measured joint angles), for the MPC and for the kernel driving the sim (IK + PD) at the SPEC
   gains and, as a probe of PD compliance, at 2x and 4x Kp and Kd.

    python benchmarks/kernel_speed_gap.py --data data/trot500 --out benchmarks/results/kernel_speed_gap.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from kresl_warp.analysis import _Runner, heading_velocity
from kresl_warp.config import atomic_write_text, gait
from kresl_warp.kernel.model import load_kernel

SPEEDS = (0.1, 0.2, 0.3, 0.4, 0.5)


def stance_sweep(feet: np.ndarray, swing: np.ndarray, dt: float, pairs: np.ndarray | None = None) -> float:
    """Mean backward speed [m/s] of stance feet in the trunk frame, from consecutive rows of
    ``feet`` (T, 4, 3) that are both stance for that foot; ``pairs`` (T-1,) keeps only some
    row pairs (e.g. those of one walk and one speed bin)."""
    st = ~swing[1:] & ~swing[:-1]
    if pairs is not None:
        st &= pairs[:, None]
    dx = (feet[1:, :, 0] - feet[:-1, :, 0]) / dt
    return float(-dx[st].mean())


def data_sweep(path: Path, dt: float = 0.005, half_bin: float = 0.05) -> list[dict]:
    d = np.load(path / "dataset.npz")
    o = np.lexsort((d["time"], d["segment"]))
    v, seg, t = d["v_cmd"][o, 0], d["segment"][o], d["time"][o]
    feet, swing = d["feet"][o].reshape(-1, 4, 3), d["swing"][o].reshape(-1, 4).astype(bool)
    same_walk = (seg[1:] == seg[:-1]) & (np.abs(np.diff(t) - dt) < 1e-4)
    rows = []
    for s in SPEEDS:
        pairs = same_walk & (np.abs(v[1:] - s) <= half_bin)
        rows.append({"vx": s, "stance_sweep": stance_sweep(feet, swing, dt, pairs), "samples": int(pairs.sum())})
    return rows


def kernel_sweep(kernel: str, dt: float = 0.005) -> list[dict]:
    g = gait("trot", t_stance=0.2)
    model = load_kernel(kernel, "cpu")
    t = np.arange(0.0, 2 * g.t_step, dt)
    phi = (np.asarray(g.theta)[None] + t[:, None] / g.t_step) % 1.0
    pn = np.where(phi <= g.r_swing, 1 + phi / g.r_swing, (phi - g.r_swing) / (1 - g.r_swing)).astype(np.float32)
    rows = []
    for s in SPEEDS:
        v = torch.tensor([[s, 0.0]] * len(t))
        with torch.no_grad():
            y = model(v, torch.zeros(len(t)), torch.from_numpy(pn)).numpy().reshape(-1, 4, 3)
        rows.append({"vx": s, "stance_sweep": stance_sweep(y, phi <= g.r_swing, dt)})
    return rows


def closed_loop(controller: str, scales=(1.0,), seconds: float = 8.0, settle: float = 3.0) -> list[dict]:
    """Realised forward speed and the stance feet's actual backward sweep (FK of the measured
    joint angles, trunk frame) for ``controller`` ("mpc" or a kernel path) at each PD gain scale."""
    from kresl_warp.kinematics import foot_positions

    cmds = np.array([[s, 0.0, 0.0] for _ in scales for s in SPEEDS], np.float32)
    gains = np.repeat([k for k in scales for _ in SPEEDS], 12).reshape(-1, 12).astype(np.float32)
    run = _Runner(controller, len(cmds), "cpu")
    run.world.kp_scale.assign(gains)
    run.world.kd_scale.assign(gains)
    run.ctrl.set_command(cmds)
    vel, feet, swing, fell = [], [], [], np.zeros(len(cmds), bool)
    for k in range(int(seconds / 0.005)):
        run.step()
        fell |= run.fallen()
        if k >= int(settle / 0.005):
            s = run.world.numpy_state()
            vel.append(heading_velocity(s)[:, 0])
            feet.append(foot_positions(s["q"]).reshape(len(cmds), 4, 3))
            swing.append(run.ctrl.cg.swing.numpy().astype(bool))
    v, feet, swing = np.mean(vel, axis=0), np.array(feet), np.array(swing)
    return [{"controller": "mpc" if controller == "mpc" else "kernel", "vx": float(c[0]), "gain_scale": float(g[0]),
             "realised": float(v[i]), "actual_stance_sweep": stance_sweep(feet[:, i], swing[:, i], 0.005),
             "fell": bool(fell[i])} for i, (c, g) in enumerate(zip(cmds, gains))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--kernel", default="kresl_warp/pretrained/kernel_base.pt")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    res = {"data": data_sweep(a.data), "kernel": kernel_sweep(a.kernel),
           "closed_loop": closed_loop("mpc") + closed_loop(a.kernel, scales=(1.0, 2.0, 4.0))}
    print("vx   data sweep  kernel sweep | MPC realised (actual sweep) | kernel realised (actual sweep) at Kp,Kd x1 / x2 / x4")
    for i, s in enumerate(SPEEDS):
        cl = [r for r in res["closed_loop"] if np.isclose(r["vx"], s)]
        print(f"{s:.1f}  {res['data'][i]['stance_sweep']:.3f}       {res['kernel'][i]['stance_sweep']:.3f}        | "
              + " | ".join(f"{r['realised']:.3f} ({r['actual_stance_sweep']:.3f})" for r in cl))
    if a.out is not None:
        atomic_write_text(a.out, json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
