"""The three evaluated controllers behind one interface, each driving a batched World on a terrain.

* ``mpc`` — the convex-MPC expert (:class:`~kresl_warp.mpc.expert.MPCExpert`), the paper's baseline;
* ``kernel`` — the frozen kernel alone: the residual environment with zero residual;
* ``kernel+agent`` — the kernel plus the trained residual policy (deterministic actions).

Every runner follows an :class:`~kresl_warp.evaluation.plan.EvalPlan` (env ``i`` = episode ``i``)
and, after each :meth:`step`, exposes this step's device flags ``fall``, ``reached``,
``blown_up`` and the SPEC ``reward`` (same fall test, reach radius and reward for all three), which
:class:`~kresl_warp.evaluation.tracker.EpisodeTracker` turns into episode results.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import torch
import warp as wp

from kresl_warp.config import PushConfig, SimConfig
from kresl_warp.envs import episode as ep
from kresl_warp.envs.config import ResidualEnvConfig
from kresl_warp.kernels.reward import reward_kernel, reward_params
from kresl_warp.sim import LaunchGraph

CONTROLLERS = ("mpc", "kernel", "kernel+agent")
"""Names accepted by ``kresl eval --controller``."""


def sim_config(num_envs: int, device: str, seed: int, base: SimConfig | None = None) -> SimConfig:
    """The evaluation world: SPEC physics (or ``base``'s), robots dropped from 0.30 m onto the
    start point; ``num_envs``, ``device`` and ``seed`` are the run's."""
    return dataclasses.replace(base or SimConfig(), num_envs=num_envs, device=device, seed=seed)


def eval_config(num_envs: int, device: str, seed: int, *, terrain: str = "flat", episode_s: float = 120.0,
                substep_stride: int = 1, env_cfg: ResidualEnvConfig | None = None) -> ResidualEnvConfig:
    """The one configuration of an evaluation world, for every controller: the world
    (:func:`sim_config`), pushes off unless the sweep starts them, and the residual env's
    command generator, fall test and reward, which the MPC runner scores with too.

    ``env_cfg``: the world's configuration (``kresl eval --set eval.env...``; default
    :func:`~kresl_warp.evaluation.config.eval_world`, the paper's); the fields a run owns
    (:data:`~kresl_warp.evaluation.config.WORLD_OWNED`: batch, device, seed, terrain, episode
    length, pushes) are set from the arguments, the rest kept. ``env_cfg`` is not changed."""
    from kresl_warp.evaluation.config import eval_world

    base = eval_world() if env_cfg is None else copy.deepcopy(env_cfg)
    return dataclasses.replace(base, sim=sim_config(num_envs, device, seed, base.sim),
                               push=PushConfig(enabled=False, substep_stride=substep_stride),
                               terrain=terrain, terrain_overrides={}, episode_s=episode_s, seed=seed)


class ResidualRunner:
    """Kernel (``policy=None``: zero residual) or kernel + residual agent, in a
    :class:`~kresl_warp.envs.ResidualEnv` in plan mode (pushes off unless the sweep asks)."""

    def __init__(self, plan, terrain_name: str, terrain, prior: torch.nn.Module, policy=None, *,
                 device: str = "cpu", seed: int = 0, episode_s: float = 120.0, substep_stride: int = 1,
                 agent_envs: np.ndarray | None = None, env_cfg: ResidualEnvConfig | None = None):
        """``agent_envs`` (optional, (E,) bool): the envs the residual agent drives; the others run
        the kernel alone (zero residual), so one world can hold both controllers. Default: all
        envs when ``policy`` is given. ``env_cfg``: the world's configuration (:func:`eval_config`)."""
        from kresl_warp.envs.residual import ResidualEnv

        n = plan.num_episodes
        cfg = eval_config(n, device, seed, terrain=terrain_name, episode_s=episode_s, substep_stride=substep_stride,
                          env_cfg=env_cfg)
        self.env = ResidualEnv(cfg, prior, terrain=terrain, plan=plan.arrays())
        self.world = self.env.world
        self.policy = policy
        self._obs = self.env.get_observations()
        self._zeros = torch.zeros((n, self.env.num_actions), device=self.env.device)
        self._agent = None
        if policy is not None and agent_envs is not None and not np.all(agent_envs):
            self._agent = torch.as_tensor(np.asarray(agent_envs, dtype=np.float32), device=self.env.device)[:, None]

    fall = property(lambda self: self.env.fall)
    reached = property(lambda self: self.env.reached)
    reward = property(lambda self: self.env.reward)
    blown_up = property(lambda self: self.world.blown_up)
    target = property(lambda self: self.env.target)

    def step(self) -> None:
        with torch.no_grad():
            actions = self._zeros if self.policy is None else self.policy(self._obs)
            if self._agent is not None:
                actions = actions * self._agent
        self._obs, _, _, _ = self.env.step(actions)

    def close(self) -> None:
        pass


class MPCRunner:
    """The MPC expert on the same plan, with the residual environment's fall test and reward
    computed by the same kernels after every step."""

    def __init__(self, plan, terrain, *, device: str = "cpu", seed: int = 0, workers: int = 0,
                 substep_stride: int = 1, env_cfg: ResidualEnvConfig | None = None):
        """``env_cfg``: the world's configuration (:func:`eval_config`): its physics, and the
        command generator (chase-law gains), gait, fall test and reward the residual runners use."""
        from kresl_warp.mpc.expert import MPCExpert
        from kresl_warp.sim import World

        n = plan.num_episodes
        cfg = eval_config(n, device, seed, substep_stride=substep_stride, env_cfg=env_cfg)
        self.cfg = cfg
        self.world = w = World(cfg.sim, push=cfg.push, terrain=terrain)
        self.expert = MPCExpert(w, gait=cfg.gait, t_stance=cfg.t_stance, workers=workers, seed=seed,
                                command=cfg.command)
        starts, targets = plan.arrays()
        pos = np.column_stack([starts[:, :2], starts[:, 2] + w.cfg.init_height])
        w.set_start(pos, starts[:, 3])
        self.expert.reset(np.ones(n, np.int32))
        d = w.device
        self._plan = wp.array(targets, dtype=float, device=d)
        self.target = self.expert.cg.target
        self.target.assign(targets[:, 0])
        self.episode, self.outcome = e, o = ep.episode_state(n, d)
        """The fall test's and reward's bookkeeping (:mod:`kresl_warp.kernels.state`)."""
        self.contact_run, self.episode_step = e.contact_run, e.episode_step
        self.distance, self.reached, self.fall = o.distance, o.reached, o.fall
        self.timeout, self.done = o.timeout, o.done
        self.count = wp.zeros(n, dtype=wp.int32, device=d)
        self.terms, self.reward = o.terms, o.reward
        self._reward_params = reward_params(cfg.reward)
        self._fall = cfg.fall
        self._d_min = float(cfg.command.d_min)
        self.blown_up = w.blown_up
        self._end = None
        self._score = LaunchGraph(self._score_launches, d, w.cfg.use_graph)
        """Fall test, reward and next target after each step, as one captured graph."""

    def watch(self, end: wp.array) -> None:
        """Solve QPs only for envs whose ``end`` flag (an
        :class:`~kresl_warp.evaluation.tracker.EpisodeTracker`'s) is still ``RUNNING``: an ended
        episode no longer counts, and its QPs would be most of the work late in a run."""
        self._end = end

    def step(self) -> None:
        self.expert.step(active=None if self._end is None else self._end.numpy() == 0)
        self._score()

    def _score_launches(self) -> None:
        w, n, d, f = self.world, self.world.num_envs, self.world.device, self._fall
        wp.launch(
            ep.termination_kernel, dim=n,
            inputs=[w.robot, w.body_contact, w.blown_up, self.target, self._d_min,
                    float(f.min_height), float(math.cos(math.radians(f.max_tilt_deg))), int(f.contact_steps),
                    2**30],
            outputs=[self.episode, self.outcome],
            device=d,
        )
        wp.launch(reward_kernel, dim=n, inputs=[w.robot, self.expert.cg.command, self._reward_params],
                  outputs=[self.outcome], device=d)
        wp.launch(_count_kernel, dim=n, inputs=[self.reached], outputs=[self.count], device=d)
        self.expert.cg.plan_targets(self.reached, self.count, self._plan)

    def close(self) -> None:
        self.expert.close()


@wp.kernel
def _count_kernel(reached: wp.array[wp.int32], count: wp.array[wp.int32]):
    i = wp.tid()
    count[i] = count[i] + reached[i]


RESIDUAL = ("kernel", "kernel+agent")
"""The controllers one :class:`ResidualRunner` world can hold side by side."""


def world_groups(controllers: list[str], together: bool) -> list[list[str]]:
    """The controllers that share a world: with ``together``, ``kernel`` and ``kernel+agent`` in
    one (the same residual environment, the agent's actions masked to its envs) and ``mpc`` in its
    own; else one world per controller. Order follows ``controllers``."""
    shared = [c for c in controllers if c in RESIDUAL] if together else []
    return [shared if c in shared else [c] for c in controllers if c not in shared[1:]]


def make_runner(controllers: str | list[str], plan, terrain_name: str, terrain, *, kernel, policy, device: str,
                seed: int, workers: int, episode_s: float, substep_stride: int = 1,
                env_cfg: ResidualEnvConfig | None = None):
    """The runner of ``controllers``: one of :data:`CONTROLLERS`, or a :func:`world_groups` group
    with the plan's episodes split into equal consecutive blocks, one per controller.
    ``kernel``/``policy``: loaded prior module and actor (``policy`` only for ``kernel+agent``).
    ``env_cfg``: the world's configuration, the same for every controller (:func:`eval_config`;
    default the paper's)."""
    group = [controllers] if isinstance(controllers, str) else list(controllers)
    for c in group:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r}")
    if group == ["mpc"]:
        return MPCRunner(plan, terrain, device=device, seed=seed, workers=workers, substep_stride=substep_stride,
                         env_cfg=env_cfg)
    if "mpc" in group:
        raise ValueError(f"mpc cannot share a world with {group}")
    agent = np.repeat([c == "kernel+agent" for c in group], plan.num_episodes // len(group))
    return ResidualRunner(plan, terrain_name, terrain, kernel, policy if agent.any() else None, device=device,
                          seed=seed, episode_s=episode_s, substep_stride=substep_stride, agent_envs=agent,
                          env_cfg=env_cfg)
