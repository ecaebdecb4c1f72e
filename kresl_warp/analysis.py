"""Kernel analyses of the paper (Sec. "Kernel Analysis"), each a PNG plus its numbers as JSON.

* :func:`velocity_tracking` — realised vs commanded velocity, one command varied and the others
  zero, for the MPC expert and each kernel (the paper's velocity-tracking figure);
* :func:`gait_transfer` — kernel-ind driving gaits it never saw (walk, bound) from trot data: the
  realised foot contacts against the gait generator's schedule;
* :func:`ext_following` — kernel-ext following ride-height and step-height commands.

All envs of one analysis run side by side in one batched World.

Runs: ``kresl analyze velocity --kernel kresl_warp/pretrained/kernel_base.pt --mpc --out runs/vel``
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kresl_warp.config import RIDE_HEIGHT, STEP_HEIGHT, T_STANCE, SimConfig, atomic_write_text, save_png

VX = np.round(np.linspace(-0.5, 0.5, 11), 3)
VY = np.round(np.linspace(-0.2, 0.2, 5), 3)
YAW = np.round(np.linspace(-np.pi / 4, np.pi / 4, 7), 3)


def _sweep_commands() -> tuple[np.ndarray, list[tuple[str, float]]]:
    rows, labels = [], []
    for name, values, k in (("vx", VX, 0), ("vy", VY, 1), ("yaw_rate", YAW, 2)):
        for v in values:
            c = np.zeros(3, np.float32)
            c[k] = v
            rows.append(c)
            labels.append((name, float(v)))
    return np.stack(rows), labels


def quat_yaw_np(q: np.ndarray) -> np.ndarray:
    """Heading of the body x axis about world z [rad] of ``(x, y, z, w)`` quaternions (..., 4)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def heading_velocity(state: dict) -> np.ndarray:
    """(vx, vy) in the heading frame and the yaw rate, (num_envs, 3), from World.numpy_state()."""
    yaw = quat_yaw_np(state["root_quat"])
    v = state["root_linvel"]
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], state["root_angvel"][:, 2]], axis=1)


class _Runner:
    """One controller (``"mpc"`` or a kernel checkpoint) on a World, behind a common step()."""

    def __init__(self, controller: str, num_envs: int, device: str, gait: str = "trot",
                 t_stance: float | None = T_STANCE, seed: int = 0):
        from kresl_warp.sim import World

        self.world = World(SimConfig(num_envs=num_envs, device=device, init_height=0.28, seed=seed))
        if controller == "mpc":
            from kresl_warp.mpc.expert import MPCExpert

            self.ctrl = MPCExpert(self.world, gait=gait, t_stance=t_stance, seed=seed)
            self.step = self.ctrl.step
        else:
            from kresl_warp.kernel.controller import KernelController
            from kresl_warp.kernel.model import load_kernel

            self.ctrl = KernelController(self.world, load_kernel(controller, "cpu"), gait=gait, t_stance=t_stance,
                                         seed=seed)
            self.step = self.world.step

    def fallen(self) -> np.ndarray:
        s = self.world.numpy_state()
        return self.world.body_contact.numpy().astype(bool) | (s["root_pos"][:, 2] < 0.12)


def velocity_tracking(controllers: dict[str, str], seconds: float = 10.0, settle: float = 3.0,
                      device: str = "cpu", out: Path | None = None, progress=None) -> dict:
    """For each controller (name -> "mpc" or kernel path), hold each sweep command for ``seconds``
    and average the realised velocity after ``settle`` s. Returns {name: rows}."""
    cmds, labels = _sweep_commands()
    result: dict = {"commands": [list(map(float, c)) for c in cmds], "labels": labels, "controllers": {}}
    steps, skip = int(seconds / 0.005), int(settle / 0.005)
    for name, controller in controllers.items():
        run = _Runner(controller, len(cmds), device)
        run.ctrl.set_command(cmds)
        vel, fell = [], np.zeros(len(cmds), bool)
        for k in range(steps):
            run.step()
            fell |= run.fallen()
            if k >= skip:
                vel.append(heading_velocity(run.world.numpy_state()))
            if progress:
                progress(name, k + 1, steps)
        mean = np.mean(vel, axis=0)
        result["controllers"][name] = {"realised": mean.tolist(), "fell": fell.tolist()}
    if out is not None:
        _write(out, "velocity_tracking", result, _plot_velocity)
    return result


def _plot_velocity(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cmds = np.asarray(result["commands"])
    labels = result["labels"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for k, (name, unit) in enumerate((("vx", "m/s"), ("vy", "m/s"), ("yaw_rate", "rad/s"))):
        ax = axes[k]
        idx = [i for i, (n, _) in enumerate(labels) if n == name]
        c = cmds[idx, k]
        ax.plot(c, c, "k--", lw=1, label="ideal")
        for ctrl, res in result["controllers"].items():
            r = np.asarray(res["realised"])[idx, k]
            line, = ax.plot(c, r, "o-", label=ctrl)
            fell = np.asarray(res["fell"])[idx]
            if fell.any():  # a fall: the mean is over a fallen robot, mark it
                ax.plot(c[fell], r[fell], "x", color="red", ms=10, mew=2)
        ax.set_xlabel(f"commanded {name} [{unit}]")
        ax.set_ylabel(f"realised {name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle("Velocity tracking: one command varied, the others zero (red x: the robot fell)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def gait_transfer(kernel: str, gaits=("walk", "bound", "trot"), vx: float = 0.3, seconds: float = 10.0,
                  device: str = "cpu", out: Path | None = None) -> dict:
    """kernel-ind driving each gait with its own SPEC t_stance: contacts vs schedule, distance, falls."""
    result: dict = {"kernel": str(kernel), "vx": vx, "gaits": {}}
    steps = int(seconds / 0.005)
    for g in gaits:
        run = _Runner(kernel, 1, device, gait=g, t_stance=None)
        run.ctrl.set_command(np.array([[vx, 0.0, 0.0]]))
        start = run.world.numpy_state()["root_pos"][0].copy()
        contact, schedule, fell = [], [], False
        for _ in range(steps):
            run.step()
            fell |= bool(run.fallen()[0])
            contact.append(run.world.foot_contact.numpy()[0].copy())
            schedule.append(1 - run.ctrl.swing.numpy()[0])
        contact, schedule = np.asarray(contact), np.asarray(schedule)
        end = run.world.numpy_state()["root_pos"][0]
        result["gaits"][g] = {
            "fell": fell, "distance_x": float(end[0] - start[0]),
            "contact_agreement": float((contact == schedule).mean()),
            "contact": contact[-400:].tolist(), "schedule": schedule[-400:].tolist(),
        }
    if out is not None:
        _write(out, "gait_transfer", result, _plot_gaits)
    return result


def _plot_gaits(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gaits = list(result["gaits"])
    fig, axes = plt.subplots(len(gaits), 1, figsize=(10, 1.8 * len(gaits)), squeeze=False)
    for ax, g in zip(axes[:, 0], gaits):
        c = np.asarray(result["gaits"][g]["contact"])
        s = np.asarray(result["gaits"][g]["schedule"])
        t = np.arange(len(c)) * 0.005
        for leg, name in enumerate(("FR", "FL", "RR", "RL")):
            on = c[:, leg] > 0
            err = c[:, leg] != s[:, leg]
            ax.fill_between(t, leg - 0.4, leg + 0.4, where=on, color="0.6", step="mid", lw=0)
            ax.fill_between(t, leg - 0.4, leg + 0.4, where=err, color="red", alpha=0.5, step="mid", lw=0)
        ax.set_yticks(range(4), ["FR", "FL", "RR", "RL"])
        agree = result["gaits"][g]["contact_agreement"]
        ax.set_title(f"{g}: grey = realised contact, red = differs from the schedule ({agree:.0%} agree)", fontsize=9)
    axes[-1, 0].set_xlabel("time [s] (last 2 s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def ext_following(kernel: str, ride_heights=(0.20, 0.24, 0.28), step_heights=(0.06, 0.12, 0.18), vx: float = 0.2,
                  seconds: float = 8.0, settle: float = 3.0, device: str = "cpu", out: Path | None = None) -> dict:
    """kernel-ext: realised trunk height per ride-height command, peak foot height per step-height
    command (ride height at its default; the other command at its default)."""
    from kresl_warp.kinematics import foot_positions

    n_r, n_s = len(ride_heights), len(step_heights)
    run = _Runner(kernel, n_r + n_s, device)
    run.ctrl.set_command(np.tile([vx, 0.0, 0.0], (n_r + n_s, 1)))
    ride = np.r_[np.asarray(ride_heights, np.float32), np.full(n_s, RIDE_HEIGHT, np.float32)]
    step = np.r_[np.full(n_r, STEP_HEIGHT, np.float32), np.asarray(step_heights, np.float32)]
    run.ctrl.ride_height.assign(ride)
    run.ctrl.step_height.assign(step)
    steps, skip = int(seconds / 0.005), int(settle / 0.005)
    heights, apex, fell = [], np.full(n_r + n_s, -np.inf), np.zeros(n_r + n_s, bool)
    for k in range(steps):
        run.step()
        fell |= run.fallen()
        if k < skip:
            continue
        s = run.world.numpy_state()
        heights.append(s["root_pos"][:, 2].copy())
        feet = foot_positions(s["q"])  # trunk frame
        x, y, z, w = s["root_quat"].T
        rot = _quat_matrix(x, y, z, w)
        world_z = np.einsum("nj,nlj->nl", rot[:, 2, :], feet) + s["root_pos"][:, 2:3]
        apex = np.maximum(apex, world_z.max(axis=1) - 0.02)  # foot-sphere bottom above the ground
    h = np.mean(heights, axis=0)
    result = {
        "kernel": str(kernel),
        "ride_height": {"commanded": list(map(float, ride_heights)), "realised_trunk_height": h[:n_r].tolist(),
                        "fell": fell[:n_r].tolist()},
        "step_height": {"commanded": list(map(float, step_heights)), "realised_foot_apex": apex[n_r:].tolist(),
                        "fell": fell[n_r:].tolist()},
    }
    if out is not None:
        _write(out, "ext_following", result, _plot_ext)
    return result


def _quat_matrix(x, y, z, w) -> np.ndarray:
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def _plot_ext(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    r = result["ride_height"]
    a.plot(r["commanded"], r["realised_trunk_height"], "o-")
    a.plot(r["commanded"], r["commanded"], "k--", lw=1)
    a.set_xlabel("ride-height command [m]")
    a.set_ylabel("realised trunk height [m]")
    s = result["step_height"]
    b.plot(s["commanded"], s["realised_foot_apex"], "o-")
    b.plot(s["commanded"], s["commanded"], "k--", lw=1)
    b.set_xlabel("step-height command [m]")
    b.set_ylabel("peak foot height [m]")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.suptitle("kernel-ext following height commands")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _write(out: Path, name: str, result: dict, plot) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / f"{name}.json", json.dumps(result, indent=1) + "\n")
    save_png(plot, out / f"{name}.png", result)
