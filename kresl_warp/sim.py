"""The batched world: N Unitree A1s, each in its own Newton world, stepped by SolverMuJoCo.

One control step (200 Hz) = the registered control hooks (command generator, gait, controller,
IK ...), then ``substeps`` x (PD + push + physics at 1 kHz), then contact and blow-up checks.
The whole control step is captured once as a graph (CUDA graph on GPU, Warp's CPU capture on
CPU) and replayed; nothing in it syncs with the host or loops over envs in Python.

Success criteria (tests/test_sim.py): 16 envs stand 5 s under PD with the trunk within 1 cm of
its settled height; a 300 N push for 0.3 s changes momentum by 90 N s.

Runs: ``kresl bench --device cpu --envs 16``
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import warp as wp

from kresl_warp import mujoco_c
from kresl_warp.config import CONTACT_GEOMS, ENGINES, NUM_JOINTS, PDConfig, PushConfig, SimConfig, STAND_Q
from kresl_warp.kernels.pd import pd_kernel
from kresl_warp.kernels.push import PushState, apply_push_kernel, push_schedule_kernel, start_push_kernel
from kresl_warp.kernels.state import JointState, PDTargets, RobotView, StartPose, TrunkState, make_struct

wp.config.log_level = wp.LOG_WARNING

ASSET = Path(__file__).parent / "assets" / "a1.xml"
"""The A1 MJCF written from the published numbers."""

TRUNK_HALF = (0.1335, 0.097, 0.057)
"""Half extents of the trunk collision box [m] (a1.xml)."""

MAX_BASE_SPEED = 50.0
"""Linear base speed [m/s] above which an env counts as blown up."""

CPU_NCONMAX = 32
"""MuJoCo-Warp contact slots per env for CPU training (:func:`size_for_cpu`). Newton's estimate is
128; the A1 walking on the training mix uses about 15 per env on average (contacts share one
buffer over all envs, so a busy env can take more than 32)."""
CPU_NJMAX = 128
"""MuJoCo-Warp constraint rows per env for CPU training. Newton's estimate is 1024; the A1 on the
training mix was seen using at most 36 (9 pyramidal contacts x 4 rows)."""


CPU_EVAL_NJMAX = 64
"""Constraint rows per env for CPU evaluation (``kresl eval --buffers cpu``). Newton's estimate is
64 on flat ground, the seesaw and the tabletop, 128 on the stairs and 1024 on the sinusoid; 64
never raises it (MuJoCo-Warp raises a buffer that the start pose already overflows), and every
``eval.json`` reports the rows and contacts its running episodes used (``buffers``)."""


def size_for_cpu(cfg: SimConfig, *, njmax: int = CPU_NJMAX) -> SimConfig:
    """Size MuJoCo-Warp's contact and constraint buffers for Warp's CPU device (``CPU_NCONMAX``
    contact slots, ``njmax`` rows: ``CPU_NJMAX`` for training, ``CPU_EVAL_NJMAX`` for evaluation)
    where ``cfg`` leaves them to Newton; returns ``cfg``.

    Many MuJoCo-Warp kernels are launched over every slot of these buffers (the heightfield CCD over
    all contact slots, the constraint update over all rows of every env) and return early on the
    unused ones: on a GPU that is free, on the CPU's one thread each slot costs time. Results are the
    same while the buffers suffice; an env whose contacts or rows overflow is flagged by the
    solver's ``overflow`` observable and reset as a blow-up (counted in ``metrics.csv``)."""
    if cfg.nconmax is None:
        cfg.nconmax = CPU_NCONMAX
    if cfg.njmax is None:
        cfg.njmax = int(njmax)
    return cfg


_NUM_JOINTS = wp.constant(NUM_JOINTS)
_ROBOT_NQ = wp.constant(7 + NUM_JOINTS)
"""Generalised coordinates of one A1: free joint (position + quaternion) and 12 leg joints."""
_ROBOT_NV = wp.constant(6 + NUM_JOINTS)
"""Generalised velocities of one A1: free joint (linear + angular) and 12 leg joints."""

# geom roles for contact classification
_ROLE_NONE = -1
_ROLE_BODY = 4  # trunk or thigh touching something: a fall indicator (calves brush the ground
# legitimately when a foot sinks into the soft contact at touch-down)


@wp.kernel
def _reset_kernel(
    mask: wp.array[wp.int32],
    default_q: wp.array2d[float],
    start: StartPose,
    stand_q: wp.array[float],
    joints: JointState,
    targets: PDTargets,
    push: PushState,
    qacc_warmstart: wp.array2d[float],
):
    """dim num_envs: put masked envs back to the default pose (``default_q``, (num_envs, world
    coordinates); legs at ``stand_q`` (12,)) at ``start.pos`` with heading ``start.yaw``; zero their
    velocities, MuJoCo warm start (num_envs, nv), feed-forward torques and push."""
    e = wp.tid()
    if mask[e] == 0:
        return
    joint_q = joints.joint_q
    joint_qd = joints.joint_qd
    q0 = joints.world_q_start[e]
    nq = joints.world_q_start[e + 1] - q0
    for i in range(nq):
        joint_q[q0 + i] = default_q[e, i]
    v0 = joints.world_qd_start[e]
    nv = joints.world_qd_start[e + 1] - v0
    for i in range(nv):
        joint_qd[v0 + i] = 0.0
    for i in range(qacc_warmstart.shape[1]):
        qacc_warmstart[e, i] = 0.0
    r = joints.q_start[e]
    p = start.pos[e]
    joint_q[r + 0] = p[0]
    joint_q[r + 1] = p[1]
    joint_q[r + 2] = p[2]
    quat = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), start.yaw[e])
    joint_q[r + 3] = quat[0]
    joint_q[r + 4] = quat[1]
    joint_q[r + 5] = quat[2]
    joint_q[r + 6] = quat[3]
    for j in range(_NUM_JOINTS):
        joint_q[r + 7 + j] = stand_q[j]
        targets.q_target[e, j] = stand_q[j]
        targets.tau_ff[e, j] = 0.0
    push.remaining[e] = 0.0


@wp.kernel
def _articulation_mask_kernel(env_mask: wp.array[wp.int32], art_world: wp.array[wp.int32], art_mask: wp.array[wp.bool]):
    """Env mask (num_envs,) -> articulation mask for newton.eval_fk (robot and terrain parts)."""
    a = wp.tid()
    w = art_world[a]
    art_mask[a] = w >= 0 and env_mask[w] != 0


@wp.kernel
def _zero_contacts_kernel(foot_contact: wp.array2d[wp.int32], body_contact: wp.array[wp.int32]):
    e = wp.tid()
    for i in range(4):
        foot_contact[e, i] = 0
    body_contact[e] = 0


@wp.kernel
def _contacts_kernel(
    nacon: wp.array[int],
    geom: wp.array[wp.vec2i],
    dist: wp.array[float],
    worldid: wp.array[int],
    geom_role: wp.array[wp.int32],
    threshold: float,
    foot_contact: wp.array2d[wp.int32],
    body_contact: wp.array[wp.int32],
):
    """dim naconmax: classify MuJoCo-Warp contacts into foot contacts and body (fall) contacts."""
    c = wp.tid()
    if c >= nacon[0]:
        return
    if dist[c] > threshold:
        return
    w = worldid[c]
    g = geom[c]
    for k in range(2):
        gi = g[k]
        if gi >= 0:
            role = geom_role[gi]
            if role >= 0 and role < 4:
                foot_contact[w, role] = 1
            elif role == 4:
                body_contact[w] = 1


@wp.kernel
def _sensor_contacts_kernel(
    sensors: wp.array3d[float],
    threshold: float,
    foot_contact: wp.array2d[wp.int32],
    body_contact: wp.array[wp.int32],
):
    """dim num_envs: the MuJoCo C engine's contact sensors (num_envs, 9, [count, nearest distance];
    feet in leg order, then trunk and thighs) -> foot contacts and body (fall) contacts, with the
    threshold of :func:`_contacts_kernel`."""
    e = wp.tid()
    body = int(0)
    for k in range(sensors.shape[1]):
        touch = int(0)
        if sensors[e, k, 0] > 0.0 and sensors[e, k, 1] <= threshold:
            touch = 1
        if k < 4:
            foot_contact[e, k] = touch
        elif touch != 0:
            body = 1
    body_contact[e] = body


@wp.kernel
def _blowup_kernel(
    joints: JointState,
    overflow: wp.array[wp.int32],
    max_speed: float,
    min_height: float,
    blown: wp.array[wp.int32],
    blowup_count: wp.array[wp.int32],
):
    """dim num_envs: flag envs with NaN/inf state, runaway base speed, a fall through the ground
    or a contact/constraint buffer overflow (the solver's ``overflow`` (num_envs,)); ``blown``
    (num_envs,) is this step's flag, ``blowup_count`` (num_envs,) counts them per env."""
    e = wp.tid()
    joint_q = joints.joint_q
    joint_qd = joints.joint_qd
    bad = int(0)
    r = joints.q_start[e]
    for i in range(_ROBOT_NQ):
        x = joint_q[r + i]
        if not wp.isfinite(x):
            bad = 1
    v = joints.qd_start[e]
    for i in range(_ROBOT_NV):
        x = joint_qd[v + i]
        if not wp.isfinite(x):
            bad = 1
    if bad == 0:
        lin = wp.vec3(joint_qd[v], joint_qd[v + 1], joint_qd[v + 2])
        if wp.length(lin) > max_speed:
            bad = 1
        if joint_q[r + 2] < min_height:
            bad = 1
    if overflow[e] != 0:
        bad = 1
    blown[e] = bad
    if bad != 0:
        blowup_count[e] = blowup_count[e] + 1


class World:
    """N A1s, each in its own Newton world, on a terrain (default: flat ground plane).

    Attributes are Warp arrays on ``cfg.device`` with leading dimension ``num_envs``; the
    ``torch`` views returned by :meth:`views` alias them (zero copy).
    """

    def __init__(
        self,
        cfg: SimConfig | None = None,
        pd: PDConfig | None = None,
        push: PushConfig | None = None,
        terrain=None,
    ):
        import newton

        wp.config.log_level = wp.LOG_WARNING  # importing newton can turn Warp's module-load messages back on
        self.cfg = cfg = cfg or SimConfig()
        self.pd = pd or PDConfig()
        self.push_cfg = push or PushConfig()
        self.terrain = terrain
        if cfg.num_envs <= 0:
            raise ValueError(f"num_envs must be > 0, got {cfg.num_envs}")
        self.num_envs = n = cfg.num_envs
        self.device = wp.get_device(cfg.device)
        self.dt = cfg.physics_dt
        self.substeps = cfg.substeps

        # --- one env's template: the robot (+ the terrain's moving parts)
        robot = newton.ModelBuilder(gravity=(0.0, 0.0, cfg.gravity))
        newton.solvers.SolverMuJoCo.register_custom_attributes(robot)
        # contact gap of the robot's shapes: Newton's 0.1 m default makes a foot test ~50 heightfield
        # prisms (MuJoCo's per-pair cap) and drop the ones under it
        robot.rigid_gap = cfg.contact_gap
        robot.add_mjcf(str(ASSET), enable_self_collisions=False, parse_visuals=False)
        stand = np.tile(np.asarray(STAND_Q, dtype=np.float32), 4)
        robot.joint_q[:3] = [0.0, 0.0, cfg.init_height]
        robot.joint_q[3:7] = [0.0, 0.0, 0.0, 1.0]
        robot.joint_q[7:19] = stand.tolist()
        for i, label in enumerate(robot.shape_label):
            if label.endswith("_foot_geom"):
                robot.shape_material_mu[i] = cfg.foot_friction
        if terrain is not None:
            terrain.add_bodies(robot)
        self._robot_template = robot

        builder = newton.ModelBuilder(gravity=(0.0, 0.0, cfg.gravity))
        newton.solvers.SolverMuJoCo.register_custom_attributes(builder)  # the terrain's heightfield base
        builder.replicate(robot, n)
        if terrain is None:
            builder.add_ground_plane()
        else:
            terrain.add_static(builder)
        self.model = model = builder.finalize(device=self.device)

        solver_kw = dict(
            solver="newton",
            iterations=cfg.solver_iterations,
            ls_iterations=cfg.ls_iterations,
            cone="pyramidal",
        )
        if cfg.nconmax is not None:
            solver_kw["nconmax"] = cfg.nconmax
        if cfg.njmax is not None:
            solver_kw["njmax"] = cfg.njmax
        if cfg.engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {cfg.engine!r}")
        self.engine = None
        """:class:`~kresl_warp.mujoco_c.MuJoCoCEngine` with ``engine="mujoco-c"``, else ``None``."""
        if cfg.engine == "mujoco-c":
            if not self.device.is_cpu:
                raise ValueError(f"engine mujoco-c runs on the CPU only, not on {self.device}")
            self.solver = mujoco_c.solver_class()(model, **solver_kw)
            self.engine = mujoco_c.MuJoCoCEngine(self.solver, n, self.dt, cfg.threads or mujoco_c.default_threads(),
                                                 cfg.c_collision)
            self.solver._mujoco_warp_step = lambda: host_call(self.engine.step)
        else:
            self.solver = newton.solvers.SolverMuJoCo(model, **solver_kw)
        self.observables = self.solver.observables(["overflow"])

        self.state_0 = model.state()
        self.state_1 = model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)

        self._index_model()
        self._allocate(stand)
        self._group()
        self.control_hooks: list[Callable[[], None]] = []
        """Per-control-step launches run before the substeps (controllers); see :meth:`step`."""
        self.graph_keys: list[Callable[[], object]] = []
        """The Python state the hooks branch on (e.g. a held command), one hashable value per
        function: a change gives the control step its own captured graph."""
        self._step_graph = LaunchGraph(self._control_step, self.device, cfg.use_graph, save=self._save_step_state)
        self.steps = 0

    # ------------------------------------------------------------------ layout
    def _index_model(self) -> None:
        m, n = self.model, self.num_envs
        labels = list(m.joint_label)
        free = [i for i, lbl in enumerate(labels) if lbl.endswith("floating_base")]
        if len(free) != n:
            raise RuntimeError(f"expected {n} robot free joints, found {len(free)}")
        jq = m.joint_q_start.numpy()
        jqd = m.joint_qd_start.numpy()
        jworld = m.joint_world.numpy()
        self.q_start = wp.array(jq[free].astype(np.int32), dtype=wp.int32, device=self.device)
        self.qd_start = wp.array(jqd[free].astype(np.int32), dtype=wp.int32, device=self.device)
        # coordinate ranges of each world (robot + moving terrain parts)
        wq = np.zeros(n + 1, dtype=np.int32)
        wqd = np.zeros(n + 1, dtype=np.int32)
        for w in range(n):
            js = np.nonzero(jworld == w)[0]
            wq[w], wqd[w] = jq[js[0]], jqd[js[0]]
            wq[w + 1], wqd[w + 1] = jq[js[-1] + 1], jqd[js[-1] + 1]
        self.nq_world = int(wq[1] - wq[0])
        self.nqd_world = int(wqd[1] - wqd[0])
        self.world_q_start = wp.array(wq, dtype=wp.int32, device=self.device)
        self.world_qd_start = wp.array(wqd, dtype=wp.int32, device=self.device)
        q0 = m.joint_q.numpy()
        self.default_q = wp.array(
            np.stack([q0[wq[w] : wq[w + 1]] for w in range(n)]).astype(np.float32), dtype=float, device=self.device
        )
        blabels = list(m.body_label)
        trunk = [i for i, lbl in enumerate(blabels) if lbl.endswith("/trunk")]
        self.trunk_body = wp.array(np.asarray(trunk, dtype=np.int32), dtype=wp.int32, device=self.device)
        self.bodies_per_env = len(blabels) // n if m.body_count % n == 0 else None

        # MuJoCo geom -> role (foot 0..3, robot body 4, other -1); identical for all worlds
        g2s = self.solver.mjc_geom_to_newton_shape.numpy()[0]
        slabels = list(m.shape_label)
        roles = np.full(len(g2s), _ROLE_NONE, dtype=np.int32)
        for g, s in enumerate(g2s):
            if s < 0:
                continue
            name = slabels[s].rsplit("/", 1)[-1]
            if name in CONTACT_GEOMS:  # feet 0..3 in leg order, then the fall-test geoms
                roles[g] = min(CONTACT_GEOMS.index(name), _ROLE_BODY)
        if (roles >= 0).sum() != len(CONTACT_GEOMS):
            raise RuntimeError("could not find the A1's foot and body geoms in the MuJoCo model")
        self.geom_role = wp.array(roles, dtype=wp.int32, device=self.device)

    def _allocate(self, stand: np.ndarray) -> None:
        n, d = self.num_envs, self.device
        self.stand_q = wp.array(stand, dtype=float, device=d)
        self.q_target = wp.array(np.tile(stand, (n, 1)), dtype=float, device=d)
        """PD joint targets q*, shape (num_envs, 12)."""
        self.kp_scale = wp.ones((n, NUM_JOINTS), dtype=float, device=d)
        """Per-joint scale of Kp (1 = SPEC gain), shape (num_envs, 12)."""
        self.kd_scale = wp.ones((n, NUM_JOINTS), dtype=float, device=d)
        """Per-joint scale of Kd (1 = SPEC gain), shape (num_envs, 12)."""
        self.tau_ff = wp.zeros((n, NUM_JOINTS), dtype=float, device=d)
        """Feed-forward joint torques added before the clamp [N m], shape (num_envs, 12)."""
        self.tau = wp.zeros((n, NUM_JOINTS), dtype=float, device=d)
        """Applied (clamped) joint torques of the last substep, shape (num_envs, 12)."""
        self.foot_contact = wp.zeros((n, 4), dtype=wp.int32, device=d)
        """Foot i touches something at the end of the control step, shape (num_envs, 4)."""
        self.body_contact = wp.zeros(n, dtype=wp.int32, device=d)
        """Trunk or a thigh touches something (a fall indicator), shape (num_envs,)."""
        self.blown_up = wp.zeros(n, dtype=wp.int32, device=d)
        """Env blew up during the last control step and was reset, shape (num_envs,)."""
        self.blowup_count = wp.zeros(n, dtype=wp.int32, device=d)
        """Blow-ups per env since construction, shape (num_envs,)."""
        self.push_force = wp.zeros(n, dtype=wp.vec3, device=d)
        self.push_point = wp.zeros(n, dtype=wp.vec3, device=d)
        self.push_remaining = wp.zeros(n, dtype=float, device=d)
        self.push_enabled = wp.full(n, 1 if self.push_cfg.enabled else 0, dtype=wp.int32, device=d)
        rng = np.random.default_rng(self.cfg.seed)
        lo, hi = self.push_cfg.interval
        self.next_push = wp.array(rng.uniform(lo, hi, n).astype(np.float32), dtype=float, device=d)
        self.push_counter = wp.zeros(n, dtype=wp.int32, device=d)
        self.reset_pos = wp.zeros(n, dtype=wp.vec3, device=d)
        """Start position used by :meth:`reset` (trunk origin, world frame), shape (num_envs,)."""
        self.reset_yaw = wp.zeros(n, dtype=float, device=d)
        """Start heading used by :meth:`reset` [rad], shape (num_envs,)."""
        origins = np.zeros((n, 3), dtype=np.float32)
        origins[:, 2] = self.cfg.init_height
        self.reset_pos.assign(origins)
        self._all = wp.ones(n, dtype=wp.int32, device=d)
        self._art_mask = wp.zeros(self.model.articulation_count, dtype=wp.bool, device=d)
        self.mjw_data = self.solver.mjw_data
        # zero-copy strided Warp views of state_0 (state_0 is never replaced, only assigned)
        jq, jqd = self.state_0.joint_q, self.state_0.joint_qd
        q_row, qd_row = self.nq_world * 4, self.nqd_world * 4
        self.root_tf = _view(jq, wp.transform, (n,), (q_row,), 0)
        """Trunk pose [p, q_xyzw] per env as a (num_envs,) transform view of ``joint_q``."""
        self.root_vel = _view(jqd, wp.spatial_vector, (n,), (qd_row,), 0)
        """Trunk (COM linear, angular) world velocity per env, (num_envs,) view of ``joint_qd``."""
        self.joint_pos = _view(jq, float, (n, NUM_JOINTS), (q_row, 4), 7 * 4)
        """Leg joint angles q, (num_envs, 12) view of ``joint_q``."""
        self.joint_vel = _view(jqd, float, (n, NUM_JOINTS), (qd_row, 4), 6 * 4)
        """Leg joint velocities qd, (num_envs, 12) view of ``joint_qd``."""

    def _group(self) -> None:
        """The kernels' structs over the arrays above (built once; the arrays are never replaced)."""
        states = (self.state_0, self.state_1)
        self.joints = {
            id(s): make_struct(JointState, joint_q=s.joint_q, joint_qd=s.joint_qd, q_start=self.q_start,
                               qd_start=self.qd_start, world_q_start=self.world_q_start,
                               world_qd_start=self.world_qd_start)
            for s in states
        }
        """:class:`~kresl_warp.kernels.state.JointState` of ``state_0`` and ``state_1``, by ``id`` of the state."""
        self.trunks = {
            id(s): make_struct(TrunkState, body=self.trunk_body, body_q=s.body_q, body_com=self.model.body_com)
            for s in states
        }
        """:class:`~kresl_warp.kernels.state.TrunkState` of ``state_0`` and ``state_1``, by ``id`` of the state."""
        self.pd_targets = make_struct(PDTargets, q_target=self.q_target, kp_scale=self.kp_scale,
                                      kd_scale=self.kd_scale, tau_ff=self.tau_ff)
        """``q_target``, ``kp_scale``, ``kd_scale``, ``tau_ff`` as one :class:`~kresl_warp.kernels.state.PDTargets`."""
        self.robot = make_struct(RobotView, root_tf=self.root_tf, root_vel=self.root_vel, joint_pos=self.joint_pos,
                                 joint_vel=self.joint_vel)
        """``root_tf``, ``root_vel``, ``joint_pos``, ``joint_vel`` as one
        :class:`~kresl_warp.kernels.state.RobotView`."""
        self.start = make_struct(StartPose, pos=self.reset_pos, yaw=self.reset_yaw)
        """``reset_pos``, ``reset_yaw`` as one :class:`~kresl_warp.kernels.state.StartPose`."""
        self.push_state = make_struct(PushState, enabled=self.push_enabled, next_push=self.next_push,
                                      counter=self.push_counter, force=self.push_force, point=self.push_point,
                                      remaining=self.push_remaining)
        """The ``push_*`` arrays, ``next_push`` as one :class:`~kresl_warp.kernels.push.PushState`."""

    # ------------------------------------------------------------------ stepping
    def _substep(self, s_in, s_out, k: int = 0) -> None:
        n = self.num_envs
        pd = self.pd
        wp.launch(
            pd_kernel,
            dim=(n, NUM_JOINTS),
            inputs=[self.joints[id(s_in)], self.pd_targets, wp.vec3(*pd.kp), wp.vec3(*pd.kd), float(pd.torque_limit)],
            outputs=[self.control.joint_f, self.tau],
            device=self.device,
        )
        wp.launch(
            apply_push_kernel,
            dim=n,
            inputs=[self.push_state, self.trunks[id(s_in)], self.dt,
                    int(k % max(int(self.push_cfg.substep_stride), 1) == 0)],
            outputs=[s_in.body_f],
            device=self.device,
        )
        self.solver.step(s_in, s_out, self.control, None, self.dt, observables=self.observables)

    def _physics(self) -> None:
        """``substeps`` x (PD + push + physics); leaves the result in ``state_0``."""
        s0, s1 = self.state_0, self.state_1
        for k in range(self.substeps):
            self._substep(s0, s1, k)
            s0, s1 = s1, s0
        if s0 is not self.state_0:
            self.state_0.assign(s0)

    def _post(self) -> None:
        n, d = self.num_envs, self.device
        data = self.mjw_data
        if self.engine is not None:
            wp.launch(_sensor_contacts_kernel, dim=n, inputs=[self.engine.contacts, float(self.cfg.contact_dist)],
                      outputs=[self.foot_contact, self.body_contact], device=d)
        else:
            wp.launch(_zero_contacts_kernel, dim=n, outputs=[self.foot_contact, self.body_contact], device=d)
            wp.launch(
                _contacts_kernel,
                dim=data.contact.dist.shape[0],
                inputs=[data.nacon, data.contact.geom, data.contact.dist, data.contact.worldid, self.geom_role,
                        float(self.cfg.contact_dist)],
                outputs=[self.foot_contact, self.body_contact],
                device=d,
            )
        wp.launch(
            _blowup_kernel,
            dim=n,
            inputs=[self.joints[id(self.state_0)], self.observables.overflow, MAX_BASE_SPEED, -1.0],
            outputs=[self.blown_up, self.blowup_count],
            device=d,
        )
        self._reset_launch(self.blown_up)

    def _push_schedule(self) -> None:
        c = self.push_cfg
        wp.launch(
            push_schedule_kernel,
            dim=self.num_envs,
            inputs=[int(self.cfg.seed), self.cfg.control_dt, float(c.interval[0]), float(c.interval[1]),
                    float(c.force[0]), float(c.force[1]), float(c.duration), wp.vec3(0.0), wp.vec3(*TRUNK_HALF)],
            outputs=[self.push_state],
            device=self.device,
        )

    def _control_step(self) -> None:
        for hook in self.control_hooks:
            hook()
        if self.push_cfg.enabled:
            self._push_schedule()
        self._physics()
        self._post()

    def _graph_key(self) -> tuple:
        """What the captured control step depends on besides its arrays: the hooks and the state they
        branch on (:attr:`graph_keys`), the push switch and the push distribution (launch arguments;
        a training curriculum changes the force range)."""
        c = self.push_cfg
        return (tuple(id(h) for h in self.control_hooks), tuple(k() for k in self.graph_keys), c.enabled,
                tuple(c.force), tuple(c.interval), c.duration)

    def step(self) -> None:
        """Advance one control step (``substeps`` physics steps). Replays the captured graph
        (captured again when the hooks or the pushes changed)."""
        self._step_graph(self._graph_key())
        self.steps += 1

    @property
    def graph(self):
        """The captured control step of the current hooks (``None`` before :meth:`capture`)."""
        return self._step_graph.graph(self._graph_key())

    def physics_step(self) -> None:
        """Bare physics: ``substeps`` solver steps with the current ``joint_f`` (benchmarks)."""
        s0, s1 = self.state_0, self.state_1
        for _ in range(self.substeps):
            self.solver.step(s0, s1, self.control, None, self.dt, observables=self.observables)
            s0, s1 = s1, s0
        if s0 is not self.state_0:
            self.state_0.assign(s0)

    def capture(self) -> None:
        """Capture the control step as one graph. The first plain step compiles the kernels and
        sizes MuJoCo-Warp's lazy buffers; the state is restored afterwards."""
        self._step_graph.capture(self._graph_key())

    def _save_step_state(self) -> Callable[[], None]:
        """Snapshot what a control step changes besides scratch (state, PD targets, pushes);
        returns the function that restores it."""
        saved = (self.model.state(), wp.clone(self.q_target), wp.clone(self.push_remaining))
        saved[0].assign(self.state_0)

        def restore() -> None:
            self.state_0.assign(saved[0])
            wp.copy(self.q_target, saved[1])
            wp.copy(self.push_remaining, saved[2])

        return restore

    # ------------------------------------------------------------------ resets and pushes
    def _reset_launch(self, mask) -> None:
        wp.launch(
            _reset_kernel,
            dim=self.num_envs,
            inputs=[mask, self.default_q, self.start, self.stand_q],
            outputs=[self.joints[id(self.state_0)], self.pd_targets, self.push_state, self.mjw_data.qacc_warmstart],
            device=self.device,
        )

    def reset(self, mask=None) -> None:
        """Reset the envs where ``mask != 0`` (all if None) to the stand pose at ``reset_pos`` /
        ``reset_yaw``. ``mask``: Warp int32 array or torch tensor of shape (num_envs,), on device."""
        import newton

        if mask is None:
            mask = self._all
        elif not isinstance(mask, wp.array):
            mask = wp.from_torch(mask.to(dtype=_torch().int32).contiguous())
        self._reset_launch(mask)
        wp.launch(_articulation_mask_kernel, dim=self.model.articulation_count,
                  inputs=[mask, self.model.articulation_world], outputs=[self._art_mask], device=self.device)
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self._art_mask)

    def set_start(self, pos: np.ndarray, yaw: np.ndarray | None = None) -> None:
        """Set per-env start positions (num_envs, 3) [m] (trunk origin) and headings (num_envs,)."""
        pos = np.asarray(pos, dtype=np.float32)
        if pos.shape != (self.num_envs, 3):
            raise ValueError(f"start positions must have shape ({self.num_envs}, 3), got {pos.shape}")
        self.reset_pos.assign(pos)
        if yaw is not None:
            yaw = np.asarray(yaw, dtype=np.float32)
            if yaw.shape != (self.num_envs,):
                raise ValueError(f"start yaw must have shape ({self.num_envs},), got {yaw.shape}")
            self.reset_yaw.assign(yaw)

    @property
    def buffers(self) -> tuple[wp.array, wp.array, int, int] | None:
        """MuJoCo-Warp's buffer use after the last physics step: (constraint rows per env (num_envs,),
        contacts of all envs (1,), rows per env available, contact slots of all envs available),
        the arrays on the device (:class:`~kresl_warp.evaluation.tracker.EpisodeTracker` keeps
        their peaks); ``None`` with the MuJoCo C engine, which sizes its buffers per env as it goes."""
        if self.engine is not None:
            return None
        d = self.mjw_data
        return d.nefc, d.nacon, int(d.njmax), int(d.naconmax)

    def push(self, force: np.ndarray, point: np.ndarray | None = None, duration: float = 0.3, mask=None) -> None:
        """Start a push on the masked envs: world-frame ``force`` (num_envs, 3) [N] applied at
        trunk-frame ``point`` (num_envs, 3) [m] (default: the trunk origin) for ``duration`` s."""
        n = self.num_envs
        force = np.asarray(force, dtype=np.float32).reshape(n, 3)
        point = np.zeros((n, 3), np.float32) if point is None else np.asarray(point, np.float32).reshape(n, 3)
        f = wp.array(force, dtype=wp.vec3, device=self.device)
        p = wp.array(point, dtype=wp.vec3, device=self.device)
        wp.launch(
            start_push_kernel,
            dim=n,
            inputs=[self._all if mask is None else mask, f, p, float(duration)],
            outputs=[self.push_state],
            device=self.device,
        )

    # ------------------------------------------------------------------ views
    def views(self) -> dict:
        """Zero-copy torch views of the state and commands (valid for the World's lifetime).

        Keys and shapes: ``root_pos`` (N,3) trunk origin, world; ``root_quat`` (N,4) xyzw;
        ``root_linvel`` (N,3) trunk COM velocity, world; ``root_angvel`` (N,3) world;
        ``q``, ``qd`` (N,12); ``q_target``, ``tau``, ``tau_ff``, ``kp_scale``, ``kd_scale`` (N,12); ``foot_contact`` (N,4);
        ``body_contact``, ``blown_up``, ``blowup_count`` (N,).
        """
        t = _torch()
        n = self.num_envs
        jq = wp.to_torch(self.state_0.joint_q).view(n, self.nq_world)
        jqd = wp.to_torch(self.state_0.joint_qd).view(n, self.nqd_world)
        return {
            "root_pos": jq[:, 0:3],
            "root_quat": jq[:, 3:7],
            "q": jq[:, 7:19],
            "root_linvel": jqd[:, 0:3],
            "root_angvel": jqd[:, 3:6],
            "qd": jqd[:, 6:18],
            "q_target": wp.to_torch(self.q_target),
            "tau_ff": wp.to_torch(self.tau_ff),
            "kp_scale": wp.to_torch(self.kp_scale),
            "kd_scale": wp.to_torch(self.kd_scale),
            "tau": wp.to_torch(self.tau),
            "foot_contact": wp.to_torch(self.foot_contact),
            "body_contact": wp.to_torch(self.body_contact),
            "blown_up": wp.to_torch(self.blown_up),
            "blowup_count": wp.to_torch(self.blowup_count),
        } if t is not None else {}

    def numpy_state(self) -> dict:
        """Host copies (for tests and logging, not for the hot path): root pose/velocities, q, qd."""
        n = self.num_envs
        jq = self.state_0.joint_q.numpy().reshape(n, self.nq_world)
        jqd = self.state_0.joint_qd.numpy().reshape(n, self.nqd_world)
        return {
            "root_pos": jq[:, 0:3], "root_quat": jq[:, 3:7], "q": jq[:, 7:19],
            "root_linvel": jqd[:, 0:3], "root_angvel": jqd[:, 3:6], "qd": jqd[:, 6:18],
        }

    @property
    def total_mass(self) -> float:
        """Mass of one robot [kg] (all bodies below the trunk in the template)."""
        t = self._robot_template
        return float(sum(m for m, lbl in zip(t.body_mass, t.body_label) if "/trunk" in lbl))


class LaunchGraph:
    """The one capture primitive: replays a function that only launches kernels as one captured
    graph (CUDA graph on GPU, Warp's CPU capture on CPU). The World's control step, the residual
    env's post step, the MPC's QP packing and the evaluation's scoring all run through it.

    ``fn`` must not read from the host, allocate, or launch anything but kernels on fixed arrays;
    ``key`` tells apart variants of ``fn`` (e.g. a Python flag it branches on). The first call
    with a ``key`` compiles and captures; later calls replay. Compiling needs one plain run:

    * without ``save`` that run is the call's own (with its effect) and the capture, which
      executes nothing, follows;
    * with ``save`` (a function that snapshots the state ``fn`` writes and returns a function
      restoring it) the plain run is undone, then ``fn`` is captured and the graph replayed once,
      so every call's effect comes from a replay (:meth:`capture` does the first two alone).

    ``use_graph=False`` always runs ``fn`` plainly.

    A host function that ``fn`` must run between its kernels (the MuJoCo C engine's physics) goes
    through :func:`host_call`: captured, the graph is split there and replayed as its kernel
    stretches with the host calls between them, in order.
    """

    def __init__(self, fn: Callable[[], None], device, use_graph: bool = True,
                 save: Callable[[], Callable[[], None]] | None = None):
        self.fn = fn
        self.device = device
        self.use_graph = bool(use_graph)
        self.save = save
        self._graphs: dict = {}

    def graph(self, key=None):
        """The captured graph of ``key`` (``None`` before its first capture)."""
        return self._graphs.get(key)

    def capture(self, key=None) -> None:
        """Compile ``fn`` by a plain run undone through ``save``, then capture it for ``key``."""
        restore = self.save()
        self.fn()
        restore()
        self._capture(key)

    def _capture(self, key) -> None:
        segments = _Segments(self.device)
        _RECORDING.append(segments)
        try:
            wp.capture_begin(device=self.device, force_module_load=False)
            try:
                self.fn()
            finally:
                segments.parts.append(wp.capture_end(device=self.device))
        finally:
            _RECORDING.pop()
        parts = segments.parts
        self._graphs[key] = parts[0] if len(parts) == 1 else tuple(parts)

    def __call__(self, key=None) -> None:
        if not self.use_graph:
            self.fn()
            return
        graph = self._graphs.get(key)
        if graph is None:
            if self.save is None:
                self.fn()
                self._capture(key)
                return
            self.capture(key)
            graph = self._graphs[key]
        replay(graph)


def replay(graph) -> None:
    """Launch a graph captured by :class:`LaunchGraph`: one Warp graph, or the tuple of kernel
    stretches and host calls of a step split by :func:`host_call`."""
    if isinstance(graph, tuple):
        for part in graph:
            part() if callable(part) else wp.capture_launch(part)
    else:
        wp.capture_launch(graph)


class _Segments:
    """The parts of a graph being captured: graphs of kernels and the host calls between them."""

    def __init__(self, device):
        self.device = device
        self.parts: list = []

    def split(self, fn: Callable[[], None]) -> None:
        self.parts.append(wp.capture_end(device=self.device))
        self.parts.append(fn)
        wp.capture_begin(device=self.device, force_module_load=False)


_RECORDING: list[_Segments] = []
"""The captures in progress (innermost last)."""


def host_call(fn: Callable[[], None]) -> None:
    """Run the host function ``fn`` as a step of the kernel sequence being launched: now, or, inside
    a :class:`LaunchGraph` capture, at its place in every replay (the graph is split around it)."""
    if _RECORDING:
        _RECORDING[-1].split(fn)
    else:
        fn()


def _view(base: wp.array, dtype, shape: tuple, strides: tuple, offset_bytes: int) -> wp.array:
    """A strided Warp view into ``base`` (no copy); the view keeps ``base`` alive."""
    v = wp.array(ptr=base.ptr + offset_bytes, dtype=dtype, shape=shape, strides=strides, device=base.device)
    v._ref = base
    return v


def _torch():
    try:
        import torch

        return torch
    except ImportError:  # pragma: no cover
        return None
