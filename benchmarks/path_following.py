"""How straight each controller walks to a target and how tight it turns around: flat ground.

    python benchmarks/path_following.py [--controllers mpc,kernel,kernel+agent] [--agent FILE]
                                        [--world section.field=value ...] [--device cpu]
                                        [--out benchmarks/results/path_following.json]

Two plans, one env per controller each (the runs are deterministic, so one is enough):

* *line*: one target 20 m straight ahead. After 12 s: distance walked and the trunk's offset
  from the straight line (y), with its heading. The command generator's chase law decides how a
  heading error turns into a lateral command; a controller that under-follows the yaw command
  drifts in heading, and a law whose velocity does not point at the target carries it off the line.
* *U-turn*: a target 5 m ahead, then the start again (5 m behind it). The overshoot beyond the
  first target (max x - 5), the widest lateral swing, the lateral offset when the robot passes the
  midpoint (x = 2.5 m) on its way back, and the realised / commanded yaw rate while the command
  turns faster than 0.1 rad/s.

``--world`` changes the evaluation world as ``kresl eval --set eval.env...`` does (e.g. another
chase law: ``--world command.k_cross=2``). These are the numbers behind the course failures at the U-turns (docs/results.md "Evaluation").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import warp as wp

from kresl_warp.analysis import quat_yaw_np
from kresl_warp.config import atomic_write_text
from kresl_warp.envs.prior import load_prior
from kresl_warp.evaluation.config import world_from_sets
from kresl_warp.evaluation.plan import EvalPlan
from kresl_warp.evaluation.runners import make_runner
from kresl_warp.pretrained import agent_path, kernel_path
from kresl_warp.train import load_policy

CONTROL_HZ = 200


def _plan(targets: list[tuple[float, float]]) -> EvalPlan:
    t = np.asarray(targets, dtype=np.float64)[None]
    return EvalPlan(starts=np.zeros((1, 4)), targets=t, start_index=np.zeros(1, int))


def _run(ctrl: str, plan: EvalPlan, seconds: float, prior, policy, device: str, world=None) -> np.ndarray:
    """(T, 6) rows every 0.1 s: time, x, y, yaw rate, commanded yaw rate, heading."""
    r = make_runner(ctrl, plan, "flat", None, kernel=prior, policy=policy, device=device, seed=0, workers=0,
                    episode_s=seconds + 10.0, env_cfg=world)
    command = r.expert.cg.command if ctrl == "mpc" else r.env.command
    rows = []
    for k in range(int(seconds * CONTROL_HZ)):
        r.step()
        if k % 20 == 19:
            tf, vel, cmd = r.world.root_tf.numpy()[0], r.world.root_vel.numpy()[0], command.numpy()[0]
            rows.append([(k + 1) / CONTROL_HZ, tf[0], tf[1], vel[5], cmd[2], float(quat_yaw_np(tf[3:7]))])
    r.close()
    return np.asarray(rows)


def line(ctrl: str, prior, policy, device: str, world=None) -> dict:
    rows = _run(ctrl, _plan([(20.0, 0.0)]), 12.0, prior, policy, device, world)
    return {"x_m": round(float(rows[-1, 1]), 3), "y_m": round(float(rows[-1, 2]), 3),
            "max_abs_y_m": round(float(np.abs(rows[:, 2]).max()), 3),
            "heading_deg": round(float(np.degrees(rows[-1, 5])), 2)}


def uturn(ctrl: str, prior, policy, device: str, world=None) -> dict:
    rows = _run(ctrl, _plan([(5.0, 0.0), (0.0, 0.0), (5.0, 0.0)]), 40.0, prior, policy, device, world)
    t, x, y, wz, cmd = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4]
    k = int(np.argmax(x))
    back = np.flatnonzero(x[k:] < 2.5)
    turning = np.abs(cmd) > 0.1
    return {"overshoot_m": round(float(x[k] - 5.0), 3), "max_abs_y_m": round(float(np.abs(y).max()), 3),
            "y_at_midpoint_back_m": round(float(y[k + back[0]]), 3) if len(back) else None,
            "t_midpoint_back_s": round(float(t[k + back[0]]), 1) if len(back) else None,
            "yaw_rate_ratio_in_turns": round(float(np.mean(wz[turning] / cmd[turning])), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="mpc,kernel,kernel+agent")
    ap.add_argument("--kernel", default=str(kernel_path("base")))
    ap.add_argument("--agent", default=str(agent_path()))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--world", action="append", default=[], help="evaluation world section.field=value")
    ap.add_argument("--out", default="benchmarks/results/path_following.json")
    a = ap.parse_args()
    world = world_from_sets(a.world)
    tdev = str(wp.device_to_torch(a.device))
    prior = load_prior(a.kernel, tdev)
    policy = load_policy(a.agent, tdev)
    out = {"command": "python benchmarks/path_following.py " + " ".join(
        f"--{k} {v}" for k, v in (("controllers", a.controllers), ("device", a.device), *(("world", w) for w in a.world))),
        "controllers": {}}
    t0 = time.time()
    for ctrl in a.controllers.split(","):
        out["controllers"][ctrl] = {"line": line(ctrl, prior, policy, a.device, world),
                                    "uturn": uturn(ctrl, prior, policy, a.device, world)}
        print(ctrl, json.dumps(out["controllers"][ctrl]), flush=True)
    out["wall_s"] = round(time.time() - t0, 1)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(a.out), json.dumps(out, indent=1) + "\n")
    print("wrote", a.out)


if __name__ == "__main__":
    main()
