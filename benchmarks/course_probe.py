"""Watch one controller on the first starts of a course: trunk pose, velocity and command every 0.1 s.

    python benchmarks/course_probe.py [--terrain seesaw] [--controller kernel+agent] [--agent FILE]
                                      [--episodes 4] [--seconds 10] [--set key=value ...]
                                      [--world section.field=value ...] [--envs 0,2] [--out probe.csv]

The protocol's plan for the terrain (same starts and targets as ``kresl eval``), the first
``--episodes`` of it; rows for the envs in ``--envs``: time, x, y, z, heading [deg], the trunk's
velocity in the heading frame (forward, left, yaw rate) and the command (vx, vy, yaw rate). It is
the probe behind docs/results.md "Seesaw: lip and incline together": where an episode fails, it
shows whether the robot stalls, yaws or slides, and ``--set`` shows which feature of the course
causes it; ``--world`` changes the evaluation world as ``kresl eval --set eval.env...`` does (e.g.
``--world command.k_cross=3``). Rows also give the trunk's roll and pitch [deg].
"""

from __future__ import annotations

import argparse
import csv
import sys

import numpy as np
import warp as wp

from kresl_warp.analysis import quat_yaw_np
from kresl_warp.envs.prior import load_prior
from kresl_warp.evaluation.config import world_from_sets
from kresl_warp.evaluation.plan import protocol_plan
from kresl_warp.evaluation.runners import CONTROLLERS, make_runner
from kresl_warp.pretrained import agent_path, kernel_path
from kresl_warp.terrains.registry import make_terrain, parse_set_options
from kresl_warp.train import load_policy

CONTROL_HZ = 200
EVERY = 20
"""Control steps between rows (0.1 s)."""


def probe(terrain: str, controller: str, episodes: int, seconds: float, sets: dict[str, str], kernel: str,
          agent: str, device: str, world: list[str] | None = None) -> np.ndarray:
    """Rows (T, E, 13): time, x, y, z, heading [deg], v_forward, v_left, yaw rate, cmd vx, vy, yaw rate,
    roll, pitch [deg]. ``world``: ``section.field=value`` changes of the evaluation world."""
    env_cfg = world_from_sets(world)
    terr = make_terrain(terrain, sets)
    plan = protocol_plan(terr, max(episodes, 4), seed=0).subset(0, episodes)
    tdev = str(wp.device_to_torch(device))
    prior = load_prior(kernel, tdev)
    policy = load_policy(agent, tdev) if controller == "kernel+agent" else None
    r = make_runner(controller, plan, terrain, terr, kernel=prior, policy=policy, device=device, seed=0, workers=0,
                    episode_s=seconds + 10.0, env_cfg=env_cfg)
    command = r.expert.cg.command if controller == "mpc" else r.env.command
    rows = []
    for k in range(int(round(seconds * CONTROL_HZ))):
        r.step()
        if k % EVERY == EVERY - 1:
            tf, vel, cmd = r.world.root_tf.numpy(), r.world.root_vel.numpy(), command.numpy()
            yaw = np.array([quat_yaw_np(q) for q in tf[:, 3:7]])
            c, s = np.cos(yaw), np.sin(yaw)
            fwd, left = c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]
            t = np.full(len(yaw), (k + 1) / CONTROL_HZ)
            qx, qy, qz, qw = tf[:, 3], tf[:, 4], tf[:, 5], tf[:, 6]
            roll = np.degrees(np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)))
            pitch = np.degrees(np.arcsin(np.clip(2 * (qw * qy - qz * qx), -1.0, 1.0)))
            rows.append(np.column_stack([t, tf[:, :3], np.degrees(yaw), fwd, left, vel[:, 5], cmd, roll, pitch]))
    r.close()
    return np.asarray(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--terrain", default="seesaw")
    ap.add_argument("--controller", default="kernel+agent", choices=CONTROLLERS)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--set", dest="sets", action="append", default=[], help="terrain parameter key=value")
    ap.add_argument("--world", action="append", default=[], help="evaluation world section.field=value")
    ap.add_argument("--envs", default="0,2", help="comma-separated episodes to print")
    ap.add_argument("--kernel", default=str(kernel_path("base")))
    ap.add_argument("--agent", default=str(agent_path()))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="", help="also write every episode's rows as CSV here")
    a = ap.parse_args()
    rows = probe(a.terrain, a.controller, a.episodes, a.seconds, parse_set_options(a.sets), a.kernel, a.agent,
                 a.device, a.world)
    envs = [int(e) for e in a.envs.split(",") if e]
    for row in rows:
        cells = [f"{row[0, 0]:5.1f}"]
        for e in envs:
            t, x, y, z, h, vf, vl, wz, cx, cy, cw, rl, pt = row[e]
            cells.append(f"x{x:6.2f} y{y:6.2f} z{z:5.2f} yaw{h:6.1f} rp({rl:5.1f},{pt:5.1f}) "
                         f"v({vf:5.2f},{vl:5.2f},{wz:5.2f}) c({cx:5.2f},{cy:5.2f},{cw:5.2f})")
        print(" | ".join(cells))
    if a.out:
        with open(a.out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode", "t", "x", "y", "z", "heading_deg", "v_forward", "v_left", "yaw_rate",
                        "cmd_vx", "cmd_vy", "cmd_yaw_rate", "roll_deg", "pitch_deg"])
            for row in rows:
                for e, v in enumerate(row):
                    w.writerow([e, *(f"{x:.4f}" for x in v)])
        print("wrote", a.out, file=sys.stderr)


if __name__ == "__main__":
    main()
