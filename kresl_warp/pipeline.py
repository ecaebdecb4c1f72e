"""The paper's Fig. 1 as one unit: command generator -> gait -> kernel -> residual -> IK -> PD.

Every controller drives a :class:`~kresl_warp.sim.World` through the same boxes, in this order,
for all envs at once on the simulation device:

=========================  ===================================================================
box                        here
=========================  ===================================================================
command generator          :meth:`CommandGait.launch` (``kernels/command.py``), chasing
                           targets from the one sampler :meth:`CommandGait.new_targets`
                           (``kernels/targets.py``)
gait generator             :meth:`CommandGait.launch` (``kernels/gait.py``)
kernel                     :class:`KernelEvaluator` (the frozen MLP in Warp,
                           ``kernels/mlp.py``; or the stand-in ``NominalPrior``'s Warp
                           twin), for every controller that has a kernel
residual (+ LPF)           :meth:`Pipeline.act` (``kernels/lpf.py``): the agent's actions,
                           scaled, clipped and filtered, added to the kernel's foot targets
IK -> PD targets           :meth:`Pipeline.act` (``kernels/ik.py``) into ``world.q_target``;
                           PD + physics run in the World's captured step (``sim.py``)
=========================  ===================================================================

The MPC expert (:mod:`kresl_warp.mpc.expert`) uses the first two boxes and replaces kernel +
residual + IK by its stance forces and swing targets.

:class:`CommandGait` owns the command/gait device state and launches; :class:`Pipeline` adds the
kernel, the residual and IK. Who calls which stage when:

* kernel controller (:class:`~kresl_warp.kernel.controller.KernelController`): all of
  :meth:`Pipeline.launch` in the World's control hook, i.e. at the start of the captured step;
* residual env (:class:`~kresl_warp.envs.residual.ResidualEnv`): the policy needs the command
  in its observation before it acts, so :meth:`Pipeline.head` and :meth:`Pipeline.evaluate_kernel`
  run at the end of the previous ``step``, in its captured post step (after resets, on the same
  state the next step starts from, so the values are those a launch at the start would
  compute); the policy then acts and :meth:`Pipeline.act` is the World's control hook;
* MPC expert: :meth:`CommandGait.launch` in its pre-step graph, its own swing/stance hook.
"""

from __future__ import annotations

import functools

import numpy as np
import warp as wp

from kresl_warp.config import NUM_JOINTS, RIDE_HEIGHT, STEP_HEIGHT, TARGET_DISTANCE, CommandConfig, FootholdConfig, GaitParams
from kresl_warp.errors import BadInput
from kresl_warp.kernels import command as cmd_k
from kresl_warp.kernels import gait as gait_k
from kresl_warp.kernels.foothold import FootholdFeedback, foothold_feedback, foothold_reset
from kresl_warp.kernels.ik import leg_ik
from kresl_warp.kernels.lpf import lpf_reset, lpf_update
from kresl_warp.kernels.mlp import denormalise_kernel, launch_dense, normalise_kernel
from kresl_warp.kernels.targets import UNBOUNDED, plan_target_kernel, target_kernel
from kresl_warp.kernels.state import make_struct
from kresl_warp.sim import host_call

_VARIANT_CODE = {"base": 0, "ind": 1, "ext": 2}


def as_mask(mask, device) -> wp.array:
    """An env mask (num_envs,) as a Warp int32 array on ``device`` (numpy, list or wp.array in)."""
    if isinstance(mask, wp.array):
        return mask
    return wp.array(np.asarray(mask, dtype=np.int32), dtype=wp.int32, device=device)


class CommandGait:
    """Command generator chasing per-env targets (or a held command) + per-env gait clocks.

    Attributes (device arrays, leading dim num_envs): ``command`` (N, 3) vx, vy, yaw rate in the
    heading frame; ``target`` (N, 2); ``sample_count`` (N,) targets drawn so far; ``arena`` (N,)
    the square targets stay in (centre x, y, half side; :data:`UNBOUNDED` by default); ``line``
    (N, 5) the line being walked (kernels/command.py); ``distance``, ``reached`` (N,); ``t`` gait
    clock (N,); ``theta`` (N, 4), ``t_stance``, ``r_swing`` (N,); ``phase``, ``phase_norm``,
    ``swing`` (N, 4).

    Args:
        world: the World driven.
        gait: gait parameters (``config.gait(name, ...)``).
        seed: seed of the target draws.
        target_range: distance of a new target [m], uniform.
        command: command generator gains and limits.
        draw_targets: draw a first target for every env now.
    """

    def __init__(self, world, gait: GaitParams, seed: int = 0, target_range: tuple[float, float] = TARGET_DISTANCE,
                 command: CommandConfig | None = None, draw_targets: bool = True):
        n, d = world.num_envs, world.device
        self.world = world
        self.gait = gait
        self.seed = int(seed)
        self.target_range = (float(target_range[0]), float(target_range[1]))
        self.gait_state = g = gait_k.gait_state(gait, n, d)
        """The gait arrays below as one :class:`~kresl_warp.kernels.gait.GaitState`."""
        self.theta, self.t_stance, self.r_swing = g.theta, g.t_stance, g.r_swing
        self.t, self.phase, self.phase_norm, self.swing = g.t, g.phase, g.phase_norm, g.swing
        self.command = wp.zeros((n, 3), dtype=float, device=d)
        self.step_phase = wp.zeros(n, dtype=wp.int32, device=d)
        self.line = wp.zeros((n, cmd_k.LINE_WIDTH), dtype=float, device=d)
        self.distance = wp.zeros(n, dtype=float, device=d)
        self.reached = wp.zeros(n, dtype=wp.int32, device=d)
        self.target = wp.zeros((n, 2), dtype=float, device=d)
        self.sample_count = wp.zeros(n, dtype=wp.int32, device=d)
        self.arena = wp.array(np.tile(np.array([0.0, 0.0, UNBOUNDED], np.float32), (n, 1)), dtype=wp.vec3, device=d)
        self.command_cfg = command or CommandConfig()
        self.params = cmd_k.command_params(self.command_cfg, control_dt=world.cfg.control_dt)
        self.chase = True
        """Whether the command generator runs (False while a fixed command is held)."""
        world.graph_keys.append(lambda: self.chase)  # a held command is its own captured step
        if draw_targets:
            self.new_targets(None)

    def set_command(self, command: np.ndarray | None) -> None:
        """Hold a fixed (num_envs, 3) command instead of chasing targets; None chases again."""
        if command is None:
            self.chase = True
            return
        self.chase = False
        self.command.assign(np.asarray(command, dtype=np.float32).reshape(self.world.num_envs, 3))

    def new_targets(self, mask, uturn_prob: float = 0.0, uturn_spread: float = 0.0) -> None:
        """New targets ``target_range`` m away for masked envs (all if None): a uniform direction
        or, with probability ``uturn_prob``, behind the trunk within ``+-uturn_spread`` rad of
        straight back; inside ``arena`` (see :data:`~kresl_warp.kernels.targets.target_kernel`)."""
        w = self.world
        m = w._all if mask is None else as_mask(mask, w.device)
        wp.launch(target_kernel, dim=w.num_envs,
                  inputs=[w.robot, m, self.seed, self.target_range[0], self.target_range[1], float(uturn_prob),
                          float(uturn_spread), self.arena],
                  outputs=[self.sample_count, self.target], device=w.device)

    def plan_targets(self, mask, count: wp.array, plan: wp.array) -> None:
        """Evaluation: the next target of a fixed plan (num_envs, K, 2) where ``mask``, the
        ``count``-th (held at the last) (:data:`~kresl_warp.kernels.targets.plan_target_kernel`)."""
        w = self.world
        wp.launch(plan_target_kernel, dim=w.num_envs, inputs=[as_mask(mask, w.device), count, plan],
                  outputs=[self.target], device=w.device)

    def launch(self) -> None:
        """One control step: command generator (when chasing), gait clock and phases."""
        w, n, d = self.world, self.world.num_envs, self.world.device
        if self.chase:
            wp.launch(cmd_k.command_step, dim=n, inputs=[w.root_tf, w.root_tf, self.target, self.params],
                      outputs=[self.command, self.step_phase, self.line, self.distance, self.reached], device=d)
        wp.launch(gait_k.gait_advance, dim=n, inputs=[self.gait_state, w.cfg.control_dt], device=d)
        wp.launch(gait_k.gait_phase, dim=(n, 4), inputs=[self.gait_state], device=d)

    def reset(self, mask) -> wp.array:
        """Gait clock (and, when chasing, the command) back to zero for masked envs; returns the mask."""
        w = self.world
        m = as_mask(mask, w.device)
        wp.launch(gait_k.gait_reset, dim=w.num_envs, inputs=[self.t, m, 0.0], device=w.device)
        if self.chase:
            wp.launch(cmd_k.command_reset, dim=w.num_envs, inputs=[m], outputs=[self.command, self.step_phase, self.line],
                      device=w.device)
        return m


# ----------------------------------------------------------------------------------------------
# Kernel: the frozen MLP, evaluated in Warp inside the captured step
# ----------------------------------------------------------------------------------------------


@wp.kernel
def kernel_features_kernel(
    variant: int,
    command: wp.array2d[float],
    phase_norm: wp.array2d[float],
    step_height: wp.array[float],
    ride_height: wp.array[float],
    rows: wp.array2d[float],
):
    """dim num_envs: raw network input rows (the layout of kresl_warp.kernel.model.kernel_features):
    base (N, 7) = v_cmd, yaw, phases; ext (N, 9) = base + step, ride; ind (4N, 8) = v_cmd, yaw,
    one phase, one-hot leg (row 4 i + leg)."""
    i = wp.tid()
    if variant == 1:
        for leg in range(4):
            r = 4 * i + leg
            rows[r, 0] = command[i, 0]
            rows[r, 1] = command[i, 1]
            rows[r, 2] = command[i, 2]
            rows[r, 3] = phase_norm[i, leg]
            for k in range(4):
                rows[r, 4 + k] = 0.0
            rows[r, 4 + leg] = 1.0
    else:
        rows[i, 0] = command[i, 0]
        rows[i, 1] = command[i, 1]
        rows[i, 2] = command[i, 2]
        for leg in range(4):
            rows[i, 3 + leg] = phase_norm[i, leg]
        if variant == 2:
            rows[i, 7] = step_height[i]
            rows[i, 8] = ride_height[i]


class WarpMLP:
    """A frozen KernelMLP as Warp arrays, evaluated with one launch per layer.

    On Warp's CPU device, which runs a kernel on one thread without vector BLAS, the dense layers
    are host calls to torch's ``addmm`` on zero-copy views of the same arrays (:func:`kresl_warp.sim.host_call`,
    inside the captured step like the rest): 5-6x faster than the tiled Warp layer at the batches
    of training and evaluation (``benchmarks/mlp_speed.py``). ``host_dense=False`` keeps the tiled
    layer on the CPU too."""

    def __init__(self, model, rows: int, device, host_dense: bool = True):
        import torch

        self.device = device
        self.rows = rows
        linears = [m for m in model.net if isinstance(m, torch.nn.Linear)]
        to = lambda t: wp.array(t.detach().cpu().numpy().astype(np.float32), dtype=float, device=device)  # noqa: E731
        self.weights = [to(m.weight.T.contiguous()) for m in linears]
        """Layer weights, transposed: (in, out)."""
        self.biases = [to(m.bias.reshape(1, -1)) for m in linears]
        self.in_mean, self.in_std = to(model.in_mean), to(model.in_std)
        self.out_mean, self.out_std = to(model.out_mean), to(model.out_std)
        self.x = wp.zeros((rows, model.in_dim), dtype=float, device=device)
        self.h = [wp.zeros((rows, w.shape[1]), dtype=float, device=device) for w in self.weights]
        self.y = wp.zeros((rows, model.out_dim), dtype=float, device=device)
        self.host_dense = bool(host_dense) and wp.get_device(device).is_cpu
        """Whether the dense layers run as torch host calls (CPU only, see the class doc)."""
        if self.host_dense:
            xs = [self.x, *self.h[:-1]]
            self._torch = [tuple(wp.to_torch(a) for a in (x, w, b, h))
                           for x, w, b, h in zip(xs, self.weights, self.biases, self.h)]
            self._host = [functools.partial(self._dense_host, k) for k in range(len(self.weights))]

    def _dense_host(self, k: int) -> None:
        import torch

        x, w, b, h = self._torch[k]
        with torch.no_grad():
            torch.addmm(b, x, w, out=h)
            if k != len(self._torch) - 1:
                h.clamp_(min=0.0)

    def launch(self, rows_in: wp.array) -> wp.array:
        """Evaluate on raw rows (rows, in_dim); returns the (rows, out_dim) output array [m]."""
        d = self.device
        wp.launch(normalise_kernel, dim=rows_in.shape, inputs=[rows_in, self.in_mean, self.in_std], outputs=[self.x],
                  device=d)
        x = self.x
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            if self.host_dense:
                host_call(self._host[k])
            else:
                launch_dense(x, w, b, k != last, self.h[k])
            x = self.h[k]
        wp.launch(denormalise_kernel, dim=self.y.shape, inputs=[x, self.out_mean, self.out_std], outputs=[self.y],
                  device=d)
        return self.y


IN_GRAPH_KERNELS = "fit-kernel checkpoints (KernelMLP) or NominalPrior"
"""The kernels :class:`KernelEvaluator` evaluates in Warp (the BadInput message names them)."""


def kernel_kind(model) -> str:
    """``"mlp"`` for a :class:`~kresl_warp.kernel.model.KernelMLP`, ``"nominal"`` for the stand-in
    :class:`~kresl_warp.envs.prior.NominalPrior`; any other module raises :class:`BadInput` (one
    line): it cannot be evaluated inside a captured step."""
    from kresl_warp.envs.prior import NominalPrior
    from kresl_warp.kernel.model import KernelMLP

    if isinstance(model, KernelMLP):
        return "mlp"
    if isinstance(model, NominalPrior):
        return "nominal"
    raise BadInput(f"the kernel is a {type(model).__name__}: only {IN_GRAPH_KERNELS} can be evaluated in the graph")


class KernelEvaluator:
    """The kernel box: (command, phases, step/ride height) -> trunk-frame foot targets ``feet``
    (num_envs, 12). No torch call and no host sync: it runs inside a captured step.

    A :class:`~kresl_warp.kernel.model.KernelMLP` (eval mode: dropout off) runs as the features
    kernel then the frozen MLP in Warp (:class:`WarpMLP`); a
    :class:`~kresl_warp.envs.prior.NominalPrior` runs as its Warp twin
    (:data:`~kresl_warp.envs.prior.nominal_feet_kernel`). The weights (or footholds) are copied
    when the evaluator is built; anything else is refused (:func:`kernel_kind`)."""

    def __init__(self, model, num_envs: int, device):
        self.kind = kernel_kind(model)
        self.num_envs = num_envs
        self.device = device
        self.variant = self.mlp = None
        if self.kind == "nominal":
            self.nominal = wp.array(model.nominal.detach().cpu().numpy().astype(np.float32).reshape(NUM_JOINTS),
                                    dtype=float, device=device)
            self.half_stance = 0.5 * float(model.t_stance)
            self.feet = wp.zeros((num_envs, NUM_JOINTS), dtype=float, device=device)
            return
        self.variant = model.variant
        rows = 4 * num_envs if self.variant == "ind" else num_envs
        self.rows = wp.zeros((rows, model.in_dim), dtype=float, device=device)
        self.mlp = WarpMLP(model, rows, device)
        self.feet = self.mlp.y.reshape((num_envs, NUM_JOINTS))
        """Kernel foot targets [m], trunk frame (for the MLP, a view of its output). Shape: (num_envs, 12)."""

    def launch(self, command: wp.array, phase_norm: wp.array, step_height: wp.array, ride_height: wp.array) -> None:
        if self.mlp is None:
            from kresl_warp.envs.prior import nominal_feet_kernel

            wp.launch(nominal_feet_kernel, dim=(self.num_envs, 4),
                      inputs=[command, phase_norm, step_height, self.nominal, self.half_stance], outputs=[self.feet],
                      device=self.device)
            return
        wp.launch(kernel_features_kernel, dim=self.num_envs,
                  inputs=[_VARIANT_CODE[self.variant], command, phase_norm, step_height, ride_height],
                  outputs=[self.rows], device=self.device)
        self.mlp.launch(self.rows)


# ----------------------------------------------------------------------------------------------
# Residual (+ LPF) and IK
# ----------------------------------------------------------------------------------------------


@wp.kernel
def residual_feet_kernel(
    actions: wp.array2d[float],
    scale: float,
    clip: float,
    alpha: float,
    prior_feet: wp.array2d[float],
    r_lpf: wp.array2d[float],
    feet: wp.array2d[float],
    q_target: wp.array2d[float],
    unreachable: wp.array2d[wp.int32],
):
    """Residual -> foot targets -> joint targets. Launch with ``dim=(num_envs, 4)``.

    ``r = clip(scale * a, +-clip)`` (a non-finite action counts as 0), ``r_lpf = alpha r +
    (1 - alpha) r_lpf``, ``feet = prior_feet + r_lpf``, then IK into ``q_target``.

    Args:
        actions: policy actions. Shape: (num_envs, 12)
        scale: residual per unit action [m].
        clip: residual bound [m].
        alpha: low-pass coefficient.
        prior_feet: the frozen kernel's trunk-frame foot targets [m] (shifted by the foothold
            feedback when it is on). Shape: (num_envs, 12)
        r_lpf: in/out filtered residual [m]. Shape: (num_envs, 12)
        feet: out, final foot targets [m]. Shape: (num_envs, 12)
        q_target: out, PD joint targets [rad]. Shape: (num_envs, 12)
        unreachable: out, 1 where IK clamped the target. Shape: (num_envs, 4), int32
    """
    i, leg = wp.tid()
    p = wp.vec3(0.0)
    for k in range(3):
        j = 3 * leg + k
        a = actions[i, j]
        if not wp.isfinite(a):
            a = 0.0
        r = wp.clamp(scale * a, -clip, clip)
        f = lpf_update(r, r_lpf[i, j], alpha)
        r_lpf[i, j] = f
        x = prior_feet[i, j] + f
        feet[i, j] = x
        p[k] = x
    qj, flag = leg_ik(leg, p)
    for k in range(3):
        q_target[i, 3 * leg + k] = qj[k]
    unreachable[i, leg] = wp.int32(flag)


class Pipeline:
    """Fig. 1 for every env of a World: :class:`CommandGait` (command generator, gait) ->
    kernel -> residual (+ LPF) -> IK into ``world.q_target`` (PD and physics follow in the World's
    step).

    Args:
        world: the World driven.
        gait: gait parameters.
        model: the frozen kernel (a :class:`~kresl_warp.kernel.model.KernelMLP` or the stand-in
            :class:`~kresl_warp.envs.prior.NominalPrior`), evaluated in Warp by a
            :class:`KernelEvaluator` (other modules: :class:`BadInput`); ``None``: no kernel box,
            ``kernel_feet`` is the caller's to write.
        seed, target_range, command, draw_targets: of the :class:`CommandGait`.
        step_height, ride_height: the kernel's height commands [m] (kernel-ext only).
        action_scale, action_clip, lpf_alpha: residual ``r_lpf = LPF(clip(scale a))`` of the
            actions ``actions`` (num_envs, 12); the defaults (1, no clip, no filter) add
            ``actions`` as metres.
        foothold: velocity feedback on the kernel's swing footholds (``kernels/foothold.py``);
            ``None`` or gain 0 (the paper) leaves the kernel's targets as they are.

    Attributes (device arrays, leading dim num_envs): ``cg``; ``step_height``, ``ride_height``
    (N,); ``kernel_feet`` (N, 12) the kernel's foot targets; ``actions``, ``r_lpf`` (N, 12);
    ``feet`` (N, 12) kernel + residual; ``unreachable`` (N, 4) IK clamped.
    """

    def __init__(self, world, gait: GaitParams, model=None, *, seed: int = 0,
                 target_range: tuple[float, float] = TARGET_DISTANCE, command: CommandConfig | None = None,
                 draw_targets: bool = True, step_height: float = STEP_HEIGHT, ride_height: float = RIDE_HEIGHT,
                 action_scale: float = 1.0, action_clip: float = UNBOUNDED, lpf_alpha: float = 1.0,
                 foothold: FootholdConfig | None = None):
        n, d = world.num_envs, world.device
        self.world = world
        self.cg = CommandGait(world, gait, seed, target_range, command, draw_targets)
        self.step_height = wp.full(n, step_height, dtype=float, device=d)
        self.ride_height = wp.full(n, ride_height, dtype=float, device=d)
        self.kernel = None if model is None else KernelEvaluator(model, n, d)
        self.kernel_feet = wp.zeros((n, NUM_JOINTS), dtype=float, device=d) if model is None else self.kernel.feet
        self.actions = wp.zeros((n, NUM_JOINTS), dtype=float, device=d)
        self.r_lpf = wp.zeros((n, NUM_JOINTS), dtype=float, device=d)
        self.feet = wp.zeros((n, NUM_JOINTS), dtype=float, device=d)
        self.unreachable = wp.zeros((n, 4), dtype=wp.int32, device=d)
        self.action_scale, self.action_clip, self.lpf_alpha = float(action_scale), float(action_clip), float(lpf_alpha)
        self.foothold = None
        self.prior_feet = self.kernel_feet
        """What the residual is added to: the kernel's targets, shifted by the foothold feedback when on."""
        if foothold is not None and foothold.gain > 0.0:
            self.foothold = make_struct(
                FootholdFeedback, gain=float(foothold.gain), deadband=float(foothold.deadband),
                limit=float(foothold.limit), offset=wp.zeros((n, NUM_JOINTS), dtype=float, device=d),
                offset_liftoff=wp.zeros((n, NUM_JOINTS), dtype=float, device=d),
                prev_swing=wp.zeros((n, 4), dtype=wp.int32, device=d))
            self.prior_feet = wp.zeros((n, NUM_JOINTS), dtype=float, device=d)

    def head(self) -> None:
        """Command generator and gait (:meth:`CommandGait.launch`)."""
        self.cg.launch()

    def evaluate_kernel(self) -> None:
        """The kernel's foot targets into ``kernel_feet`` (nothing without a model)."""
        if self.kernel is not None:
            self.kernel.launch(self.cg.command, self.cg.phase_norm, self.step_height, self.ride_height)

    def act(self) -> None:
        """Foothold feedback (when on), residual (+ LPF) added to the kernel's targets, then IK into
        the World's PD targets."""
        w = self.world
        if self.foothold is not None:
            wp.launch(foothold_feedback, dim=(w.num_envs, 4),
                      inputs=[w.robot, self.cg.gait_state, self.cg.command, self.foothold, self.kernel_feet],
                      outputs=[self.prior_feet], device=w.device)
        wp.launch(residual_feet_kernel, dim=(w.num_envs, 4),
                  inputs=[self.actions, self.action_scale, self.action_clip, self.lpf_alpha, self.prior_feet],
                  outputs=[self.r_lpf, self.feet, w.q_target, self.unreachable], device=w.device)

    def reset(self, mask) -> wp.array:
        """Masked envs: gait clock, chased command and the residual filter back to zero; returns
        the mask."""
        m = self.cg.reset(mask)
        wp.launch(lpf_reset, dim=(self.world.num_envs, NUM_JOINTS), inputs=[m, self.r_lpf, 0.0],
                  device=self.world.device)
        if self.foothold is not None:
            wp.launch(foothold_reset, dim=(self.world.num_envs, 4), inputs=[m, self.foothold], device=self.world.device)
        return m

    def launch(self) -> None:
        """The whole control step's boxes, in order (a World control hook, captured with the step)."""
        self.head()
        self.evaluate_kernel()
        self.act()
