"""The residual-learning environment: rsl-rl-lib's ``VecEnv`` over the batched world.

Per 200 Hz step, for every env at once (SPEC "Residual agent"; the boxes of paper Fig. 1 are
those of :mod:`kresl_warp.pipeline`, shared with the kernel controller and the MPC expert):

    obs_t --policy--> a_t (12)                                    torch, on the device
    a_t copied into the pipeline's actions                        torch copy
    r = clip(0.05 a_t, +-0.05 m) -> LPF -> + kernel feet -> IK    Pipeline.act, the World's hook
    5 x (PD + push + physics at 1 kHz)                            world graph (Warp)
    falls / time-outs / target reached -> reward -> statistics -> reset finished episodes
    (random tile of the training mix, heading, target) -> new targets (pipeline's sampler)
    -> command generator -> gait clock -> kernel feet -> obs_t+1  post graph (Warp)

The command generator, the gait and the kernel run at the end of a step, not at the start of the
next: the policy observes the command it acts on. Nothing changes the state between the two, so
the values are those a launch at the start of the step would compute.

The frozen kernel is evaluated in Warp inside the post graph (:meth:`Pipeline.evaluate_kernel`,
:class:`~kresl_warp.pipeline.KernelEvaluator`): the ``prior`` module's weights (a fit-kernel
``KernelMLP``) or footholds (the stand-in ``NominalPrior``) are copied into Warp arrays when the
env is built, and the module itself is not called. Observations, rewards, done flags and
statistics live in Warp arrays read through zero-copy torch views; nothing syncs with the host
during a step. ``step`` returns fresh copies (rsl-rl keeps the observation of step t while step
t+1 runs), made on the device: copying the actions in and these out is all its torch work.

On CUDA every Warp launch and graph replay of the env goes to one torch stream (through
``wp.stream_from_torch``): torch's current stream when the env is built, or a new stream when
that is the legacy default stream (graphs cannot be captured on it); it also becomes Warp's
current stream on the device. When the caller's torch stream differs, ``step`` orders the two
with stream waits, not host syncs (``kresl train`` runs everything on the env's stream).

Episodes last 60 s; a fall, a time-out or a blow-up ends one (``FallConfig`` documents the fall
test). Success, targets per episode, falls and every reward term are summed per env on the
device and read once per PPO iteration with :meth:`ResidualEnv.pop_stats`.

Success criteria (tests/test_envs.py): the reward kernel matches its NumPy twin; an env with the
stand-in kernel steps on the CPU with finite observations, falls are detected and reset, reached
targets pay the bonus and get redrawn. tests/test_kernel_in_graph.py: the in-graph kernel feet
equal the torch kernel's forward (every variant, and ``NominalPrior``), other modules are refused.

Runs: ``python -m pytest tests/test_envs.py tests/test_kernel_in_graph.py -q``
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from kresl_warp.config import NUM_JOINTS, gait, to_dict
from kresl_warp.envs import episode as ep
from kresl_warp.envs.config import ResidualEnvConfig
from kresl_warp.envs.observation import OBS_DIM, observation_kernel
from kresl_warp.kernels.reward import reward_kernel, reward_params
from kresl_warp.pipeline import Pipeline, kernel_kind


def make_terrain_for(cfg: ResidualEnvConfig):
    """The terrain object of ``cfg.terrain`` (``None`` for ``flat``: the world's ground plane)."""
    if cfg.terrain == "flat" and not cfg.terrain_overrides:
        return None
    from kresl_warp.terrains.registry import make_terrain

    return make_terrain(cfg.terrain, cfg.terrain_overrides)


class ResidualEnv(VecEnv):
    """N A1s driven by a frozen kernel plus a learned foot-position residual.

    Args:
        cfg: environment configuration (``cfg.sim.num_envs`` envs on ``cfg.sim.device``).
        prior: the frozen kernel (see :mod:`kresl_warp.envs.prior`): a fit-kernel ``KernelMLP``
            (what :func:`~kresl_warp.envs.prior.load_prior` returns, eval mode) or a
            ``NominalPrior``, copied into Warp when the env is built; another module raises
            :class:`~kresl_warp.errors.BadInput`.
        terrain: a terrain object overriding ``cfg.terrain`` (``None``: build ``cfg.terrain``).
        plan: evaluation mode (``kresl eval``): ``(starts (num_envs, 4) = x, y, ground z, yaw;
            targets (num_envs, K, 2))`` — every episode of env ``i`` starts at ``starts[i]`` and
            follows ``targets[i]`` in order instead of random spawns and targets.
    """

    num_actions = NUM_JOINTS
    """12 foot-position residuals (xyz per leg, trunk frame), in units of ``cfg.action_scale``."""
    num_obs = OBS_DIM
    """54, see :mod:`kresl_warp.envs.observation`."""

    def __init__(self, cfg: ResidualEnvConfig, prior: torch.nn.Module, terrain=None, plan=None):
        from kresl_warp.sim import World

        self.env_cfg = cfg
        self.cfg = to_dict(cfg)
        """Configuration as a plain dict (rsl-rl's ``VecEnv.cfg``)."""
        self.num_envs = cfg.sim.num_envs
        self.max_episode_length = cfg.max_episode_steps
        self.wp_device = d = wp.get_device(cfg.sim.device)
        self.device = str(wp.device_to_torch(d))
        """Torch device of every tensor the env hands out."""
        kernel_kind(prior)  # refuse a kernel the graph cannot evaluate before building the world
        self.prior = prior
        if terrain is None:
            terrain = make_terrain_for(cfg)
        self.terrain = terrain
        self.plan = plan
        self._setup_streams()

        with self._on_stream():
            self.world = World(cfg.sim, cfg.pd, cfg.push, terrain=terrain)
            self._allocate()
            self.world.control_hooks.append(self.pipe.act)
            self._capture()
            self.reset()

    # the command/gait state (the pipeline's), for readers of the env
    command = property(lambda self: self.cg.command)
    """``(vx, vy, yaw_rate)`` in the heading frame. Shape: (num_envs, 3)."""
    target = property(lambda self: self.cg.target)
    """Planar target (world) [m]. Shape: (num_envs, 2)."""
    phase_norm = property(lambda self: self.cg.phase_norm)
    """Normalised leg phases (kernel input). Shape: (num_envs, 4)."""

    # ------------------------------------------------------------------ setup
    def _allocate(self) -> None:
        cfg, n, d = self.env_cfg, self.num_envs, self.wp_device
        z = wp.zeros
        # the pipeline (command generator, gait, the kernel in Warp, residual + LPF, IK); targets
        # are drawn by reset
        self.pipe = pipe = Pipeline(
            self.world, gait(cfg.gait, t_stance=cfg.t_stance), self.prior, seed=cfg.seed + 2,
            target_range=cfg.target_distance, command=cfg.command, draw_targets=False, step_height=cfg.step_height,
            ride_height=cfg.ride_height, action_scale=cfg.action_scale, action_clip=cfg.action_clip,
            lpf_alpha=cfg.lpf.alpha, foothold=cfg.foothold)
        self.cg = pipe.cg
        self.actions = pipe.actions
        """Policy actions of this step. Shape: (num_envs, 12)."""
        self.prior_feet = pipe.kernel_feet
        """The kernel's foot targets [m], trunk frame, for the next step (evaluated with the
        command and phases at the end of the last step or reset). Shape: (num_envs, 12)."""
        self.r_lpf = pipe.r_lpf
        """Filtered residual [m]. Shape: (num_envs, 12)."""
        self.feet = pipe.feet
        """Final foot targets [m] (kernel + residual). Shape: (num_envs, 12)."""
        # episodes
        plan = ep.SpawnPlan.for_terrain(self.terrain, cfg.target_margin)
        self.spawn_plan = plan
        self._spawn = plan.to_device(d)
        if self.plan is not None:
            starts, targets = (np.asarray(a, dtype=np.float32) for a in self.plan)
            if starts.shape != (n, 4) or targets.ndim != 3 or targets.shape[0] != n or targets.shape[2] != 2:
                raise ValueError(f"plan must be starts ({n}, 4) and targets ({n}, K, 2); got {starts.shape}, "
                                 f"{targets.shape}")
            self._plan_starts = wp.array(starts, dtype=wp.vec4, device=d)
            self._plan_targets = wp.array(targets, dtype=float, device=d)
        self.episode, self.outcome = e, o = ep.episode_state(n, d)
        """The episode bookkeeping (:class:`~kresl_warp.kernels.state.EpisodeState`) and the
        step's outcome (:class:`~kresl_warp.kernels.state.StepOutcome`); their arrays are also
        attributes: ``episode_step``, ``targets_reached`` (this episode), ``distance``, ``fall``,
        ``timeout`` (60 s or a blow-up), ``done``, ``terms``, ``reward`` ... (num_envs,)."""
        self.episode_index, self.episode_step, self.targets_reached = e.episode_index, e.episode_step, e.targets_reached
        self.contact_run, self.ground_z = e.contact_run, e.ground_z
        self.distance, self.reached, self.fall = o.distance, o.reached, o.fall
        self.timeout, self.done = o.timeout, o.done
        self.need_target, self.terms, self.reward = o.need_target, o.terms, o.reward
        self.stats = z((n, ep.NUM_STATS), dtype=float, device=d)
        """Per-env sums (``episode.STAT_NAMES``) since the last :meth:`pop_stats`."""
        self.obs = z((n, OBS_DIM), dtype=float, device=d)
        """Observation. Shape: (num_envs, 54)."""
        self._ones = wp.ones(n, dtype=wp.int32, device=d)
        self.reward_params = reward_params(cfg.reward)

        # zero-copy torch views
        t = wp.to_torch
        self._actions_t = t(self.actions)
        self._obs_t = t(self.obs)
        self._reward_t = t(self.reward)
        self._done_t = t(self.done)
        self._timeout_t = t(self.timeout)
        self._stats_t = t(self.stats)
        self._episode_step_t = t(self.episode_step)

    def _setup_streams(self) -> None:
        self._torch_stream = None
        self._wp_stream = None
        if not self.wp_device.is_cuda:
            return
        tdev = torch.device(self.device)
        s = torch.cuda.current_stream(tdev)
        if s == torch.cuda.default_stream(tdev):
            s = torch.cuda.Stream(tdev)
        self._torch_stream = s
        self._wp_stream = wp.stream_from_torch(s)
        # Warp's current stream on this device from now on: Warp reads of the env's arrays
        # (``.numpy()``, ``.assign()``) are then ordered after its steps.
        wp.set_stream(self._wp_stream, device=self.wp_device)

    @property
    def torch_stream(self):
        """The torch CUDA stream the env runs on (``None`` on the CPU)."""
        return self._torch_stream

    @contextlib.contextmanager
    def _on_stream(self):
        """Run torch and Warp work on the env's stream, ordered after/before the caller's.

        Yields the caller's stream when it is another one (tensors handed back must then be
        passed to :meth:`_hand_over`), else ``None``."""
        if self._torch_stream is None:
            yield None
            return
        caller = torch.cuda.current_stream(torch.device(self.device))
        other = caller != self._torch_stream
        if other:
            self._torch_stream.wait_stream(caller)
        with torch.cuda.stream(self._torch_stream), wp.ScopedStream(self._wp_stream, sync_enter=False):
            yield caller if other else None
        if other:
            caller.wait_stream(self._torch_stream)

    @staticmethod
    def _hand_over(caller, *tensors: torch.Tensor) -> None:
        """Tell torch's allocator that ``tensors`` (made on the env's stream) are used on ``caller``."""
        if caller is not None:
            for t in tensors:
                t.record_stream(caller)

    def _capture(self) -> None:
        """Capture the world's control step and the post step (kernels compiled by a plain run
        first); :meth:`reset` afterwards undoes the warm-up runs."""
        from kresl_warp.sim import LaunchGraph

        self.world.capture()
        self._post = LaunchGraph(self._post_launches, self.wp_device, self.world.cfg.use_graph)
        self._post()

    # ------------------------------------------------------------------ launches
    def _post_launches(self) -> None:
        w, c, n, d = self.world, self.env_cfg, self.num_envs, self.wp_device
        f = c.fall
        wp.launch(
            ep.termination_kernel, dim=n,
            inputs=[w.robot, w.body_contact, w.blown_up, self.cg.target, float(c.command.d_min),
                    float(f.min_height), float(math.cos(math.radians(f.max_tilt_deg))), int(f.contact_steps),
                    int(self.max_episode_length)],
            outputs=[self.episode, self.outcome],
            device=d,
        )
        wp.launch(reward_kernel, dim=n, inputs=[w.robot, self.cg.command, self.reward_params], outputs=[self.outcome],
                  device=d)
        wp.launch(ep.episode_stats_kernel, dim=n, inputs=[w.blown_up], outputs=[self.episode, self.outcome, self.stats],
                  device=d)
        self._start_episodes(self.done, self.need_target)

    def _start_episodes(self, mask: wp.array, need_target: wp.array) -> None:
        """Reset envs where ``mask`` (new start, world reset, command/gait/filter/counters), draw
        targets where ``need_target``, then run the command generator, the gait and the kernel
        (the pipeline's first three boxes, for the next step) and build the observation."""
        w, c, n, d, cg = self.world, self.env_cfg, self.num_envs, self.wp_device, self.cg
        wp.launch(ep.clear_episode_kernel, dim=n, inputs=[mask], outputs=[self.episode], device=d)
        if self.plan is None:
            wp.launch(ep.respawn_kernel, dim=n, inputs=[mask, int(c.seed) + 1, self._spawn, float(c.sim.init_height)],
                      outputs=[self.episode, w.start, cg.arena], device=d)
        else:
            wp.launch(ep.plan_respawn_kernel, dim=n, inputs=[mask, self._plan_starts, float(c.sim.init_height)],
                      outputs=[self.episode, w.start, cg.arena], device=d)
        w.reset(mask)
        self.pipe.reset(mask)
        if self.plan is None:
            cg.new_targets(need_target, c.target_uturn_prob, c.target_uturn_spread)
        else:
            cg.plan_targets(need_target, self.targets_reached, self._plan_targets)
        self.pipe.head()
        self.pipe.evaluate_kernel()
        wp.launch(
            observation_kernel, dim=n,
            inputs=[w.robot, cg.command, w.foot_contact, mask, self.r_lpf],
            outputs=[self.obs], device=d,
        )

    # ------------------------------------------------------------------ VecEnv
    def reset(self) -> TensorDict:
        """Start a new episode in every env (reproducible from ``cfg.seed``) and zero the
        statistics. Returns the first observation."""
        with self._on_stream():
            for a in (self.episode_index, self.cg.sample_count, self.stats, self.done, self.reward, self.timeout,
                      self.fall, self.reached, self.terms):
                a.zero_()
            self._start_episodes(self._ones, self._ones)
        return self.get_observations()

    def get_observations(self) -> TensorDict:
        """The current observation, group ``"policy"`` (a copy). Shape: (num_envs, 54)."""
        with self._on_stream() as caller:
            obs = self._obs_t.clone()
            self._hand_over(caller, obs)
            return self._wrap(obs)

    def _wrap(self, obs: torch.Tensor) -> TensorDict:
        return TensorDict({"policy": obs}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply ``actions`` (num_envs, 12) for one 200 Hz control step.

        Returns ``(obs, rewards (num_envs,), dones (num_envs,) int32, {"time_outs": (num_envs,)
        int32})``, all fresh tensors on :attr:`device`; finished episodes are already reset and
        ``obs`` is the first observation of their next episode.
        """
        with self._on_stream() as caller:
            with torch.no_grad():
                self._actions_t.copy_(actions)
            self.world.step()
            self._post()
            out = (self._obs_t.clone(), self._reward_t.clone(), self._done_t.clone(), self._timeout_t.clone())
            self._hand_over(caller, actions, *out)
            return self._wrap(out[0]), out[1], out[2], {"time_outs": out[3]}

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Control steps into each episode (a zero-copy view). Shape: (num_envs,), int32."""
        return self._episode_step_t

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        with self._on_stream():
            self._episode_step_t.copy_(value.to(self._episode_step_t.device))

    # ------------------------------------------------------------------ statistics
    def pop_stats(self) -> dict[str, float]:
        """Sums over all envs since the last call (``episode.STAT_NAMES``), then zeroes them.
        One device-to-host copy: call it once per PPO iteration, not per step."""
        with self._on_stream():
            tot = self._stats_t.sum(dim=0).cpu().numpy().astype(np.float64)
            self._stats_t.zero_()
        return {name: float(v) for name, v in zip(ep.STAT_NAMES, tot)}
