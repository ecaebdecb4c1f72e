"""Per-env bookkeeping of evaluation episodes, on the device (one kernel launch per control step).

An evaluation episode of env ``i`` ends at the first of: a fall, a physics blow-up, all planned
targets reached (success), or ``time_per_target`` seconds without reaching the next target
(time-out). Until then the tracker sums the step reward and counts targets; afterwards the env
may keep moving (or be reset by its controller), which no longer counts.
"""

from __future__ import annotations

import numpy as np
import warp as wp

RUNNING, SUCCESS, FALL, TIMEOUT, BLOWUP = 0, 1, 2, 3, 4
END_NAMES = {RUNNING: "running", SUCCESS: "success", FALL: "fall", TIMEOUT: "timeout", BLOWUP: "blowup"}


@wp.kernel
def track_kernel(
    fall: wp.array[wp.int32],
    reached: wp.array[wp.int32],
    blown_up: wp.array[wp.int32],
    reward: wp.array[float],
    num_targets: int,
    limit_steps: int,
    end: wp.array[wp.int32],
    steps: wp.array[wp.int32],
    since_target: wp.array[wp.int32],
    targets: wp.array[wp.int32],
    reward_sum: wp.array[float],
):
    """Advance every running episode by one control step. Launch with ``dim=num_envs``.

    Args:
        fall, reached, blown_up: this step's flags of the controller. Shape: (num_envs,), int32
        reward: this step's SPEC reward. Shape: (num_envs,)
        num_targets: targets of the plan (success when all are reached).
        limit_steps: control steps allowed per target.
        end: in/out end reason (``RUNNING`` while the episode counts). Shape: (num_envs,), int32
        steps, since_target, targets: in/out counters. Shape: (num_envs,), int32
        reward_sum: in/out summed reward. Shape: (num_envs,)
    """
    i = wp.tid()
    if end[i] != 0:
        return
    if blown_up[i] != 0:
        end[i] = 4
        return
    steps[i] = steps[i] + 1
    reward_sum[i] = reward_sum[i] + reward[i]
    since_target[i] = since_target[i] + 1
    if reached[i] != 0:
        targets[i] = targets[i] + 1
        since_target[i] = 0
    if fall[i] != 0:
        end[i] = 2
    elif targets[i] >= num_targets:
        end[i] = 1
    elif since_target[i] >= limit_steps:
        end[i] = 3


@wp.kernel
def buffer_peak_kernel(
    end: wp.array[wp.int32],
    rows: wp.array[wp.int32],
    contacts: wp.array[wp.int32],
    rows_peak: wp.array[wp.int32],
    contacts_peak: wp.array[wp.int32],
):
    """Keep the peak buffer use of every running episode. Launch with ``dim=num_envs``.

    Args:
        end: end reasons (``RUNNING`` while the episode counts). Shape: (num_envs,), int32
        rows: MuJoCo-Warp constraint rows of each env. Shape: (num_envs,), int32
        contacts: contacts of all envs together. Shape: (1,), int32
        rows_peak, contacts_peak: in/out peaks while the episode ran. Shape: (num_envs,), int32
    """
    i = wp.tid()
    if end[i] != 0:
        return
    rows_peak[i] = wp.max(rows_peak[i], rows[i])
    contacts_peak[i] = wp.max(contacts_peak[i], contacts[0])


class EpisodeTracker:
    """Device counters of ``num_envs`` evaluation episodes (see the module docstring)."""

    def __init__(self, num_envs: int, device, num_targets: int, limit_steps: int):
        z = lambda dtype: wp.zeros(num_envs, dtype=dtype, device=device)  # noqa: E731
        self.num_envs, self.device = int(num_envs), device
        self.num_targets, self.limit_steps = int(num_targets), int(limit_steps)
        self.end = z(wp.int32)
        self.steps = z(wp.int32)
        self.since_target = z(wp.int32)
        self.targets = z(wp.int32)
        self.reward_sum = z(float)
        self.rows_peak = z(wp.int32)
        self.contacts_peak = z(wp.int32)
        self.capacity = (0, 0)
        """(constraint rows per env, contact slots of the world) of the watched buffers."""

    def update(self, fall: wp.array, reached: wp.array, blown_up: wp.array, reward: wp.array,
               buffers: tuple | None = None) -> None:
        """One control step of every env (device only, no host sync). ``buffers``: the world's
        :attr:`~kresl_warp.sim.World.buffers` after this step, whose peaks the running episodes keep."""
        if buffers is not None:
            rows, contacts, *cap = buffers
            self.capacity = tuple(cap)
            wp.launch(buffer_peak_kernel, dim=self.num_envs, inputs=[self.end, rows, contacts],
                      outputs=[self.rows_peak, self.contacts_peak], device=self.device)
        wp.launch(track_kernel, dim=self.num_envs,
                  inputs=[fall, reached, blown_up, reward, self.num_targets, self.limit_steps],
                  outputs=[self.end, self.steps, self.since_target, self.targets, self.reward_sum],
                  device=self.device)

    def all_done(self) -> bool:
        """Whether every episode has ended (one host read)."""
        return bool((self.end.numpy() != RUNNING).all())

    def results(self) -> dict[str, np.ndarray]:
        """Per-episode results (host copies): ``end`` reason, ``steps``, ``targets`` reached,
        ``reward_per_step``, ``success`` and ``fell`` flags; with buffers watched also ``rows_peak``
        and ``contacts_peak`` (the episode's peak constraint rows and its world's peak contacts) beside
        ``rows_capacity`` and ``contacts_capacity``."""
        end = self.end.numpy().copy()
        steps = self.steps.numpy().copy()
        rsum = self.reward_sum.numpy().astype(np.float64)
        return {
            "end": end,
            "steps": steps,
            "targets": self.targets.numpy().copy(),
            "reward_per_step": rsum / np.maximum(steps, 1),
            "success": end == SUCCESS,
            "fell": end == FALL,
            **({"rows_peak": self.rows_peak.numpy().copy(), "rows_capacity": np.full(self.num_envs, self.capacity[0]),
                "contacts_peak": self.contacts_peak.numpy().copy(),
                "contacts_capacity": np.full(self.num_envs, self.capacity[1])} if self.capacity[0] else {}),
        }
