"""MuJoCo C as the physics engine of a CPU World (``SimConfig.engine = "mujoco-c"``, issue #26).

Newton's SolverMuJoCo normally steps MuJoCo-Warp. Warp runs a CPU kernel on one thread and
launches many of MuJoCo-Warp's kernels over every buffer slot, so on a CPU the same A1 steps about
twice as fast per core in MuJoCo's C library, which also runs a batch of envs on several threads
(``mujoco.rollout``). This engine keeps everything else of the World as it is — Newton's model,
its state arrays, the conversion of joint coordinates and forces to MuJoCo's (``qpos``, ``qvel``,
``qfrc_applied``, ``xfrc_applied``, written into MuJoCo-Warp's per-env data arrays by Newton's
own kernels) and back — and replaces only the integration: one C ``mj_step`` per env and
substep, all envs in one ``rollout`` call, from and into those same arrays (zero-copy NumPy views
on the CPU). So the two engines share the model compiled by Newton (bodies, geoms, friction,
solver options, contact gap) and differ only in the library that integrates it.

Per substep, per env:

* state in: ``qpos``, ``qvel`` of MuJoCo-Warp's data (Newton wrote them from ``joint_q``/``joint_qd``);
* forces: ``qfrc_applied`` (PD torques) and ``xfrc_applied`` (pushes), written by Newton;
* warm start: ``qacc_warmstart``; the rollout does not return MuJoCo's own, so the next one is the
  acceleration of this step, ``(qvel_out - qvel_in) / dt`` (MuJoCo's Newton solver starts from
  the better of the warm start and the unconstrained acceleration, so this only saves iterations);
  a reset zeroes it as it does for MuJoCo-Warp;
* contacts: one MuJoCo *contact sensor* per foot and per fall-test geom (trunk, thighs), matching
  any contact of that geom, reporting the nearest one's signed distance. The World classifies them
  against ``SimConfig.contact_dist`` as it classifies MuJoCo-Warp's contact list.

The rollout is a host call inside the control step, so the World's captured graph is split around
it (:class:`kresl_warp.sim.LaunchGraph`): each stretch of kernels between two physics calls is
replayed as its own graph.

Not covered: MuJoCo-Warp's buffer observables (rows and contact slots: C sizes them per env as it
goes, so there is nothing to overflow; ``World.buffers`` is ``None``), CUDA (MuJoCo C runs on the
host; a CUDA World refuses this engine).

Convex collision (``SimConfig.c_collision``): C collides a foot with every prism of a heightfield as
its own convex solid. With C's default GJK/EPA (``native``) a foot pressed 1-2 cm into the soft
contact on a slope is held by the walls between neighbouring prisms, where MuJoCo-Warp lifts it out
through the surface, and the MPC and the kernel are tripped on the sinusoid's waves. MuJoCo's legacy
libccd MPR (``libccd``, the default here) pushes it out along the line between the centres, through
the top, as MuJoCo-Warp does (docs/cpu_training.md, "The MuJoCo C engine").

Tests: tests/test_mujoco_c.py (standing, walking under the kernel and falling against MuJoCo-Warp).
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

from kresl_warp.config import CONTACT_GEOMS as SENSOR_GEOMS  # one contact sensor each, in this order

SENSOR_WIDTH = 2
"""Values per contact sensor: the number of matching contacts (0 or 1: the nearest is kept) and
the nearest one's signed distance [m]."""


def default_threads(ranks: int | None = None) -> int:
    """Threads for the rollout when ``SimConfig.threads`` is 0: the cores this process may use,
    shared between ``ranks`` processes on the machine (default: torchrun's ``LOCAL_WORLD_SIZE``)."""
    if ranks is None:
        ranks = int(os.environ.get("LOCAL_WORLD_SIZE", "1") or 1)
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores // max(int(ranks), 1))


def solver_class():
    """SolverMuJoCo with one MuJoCo contact sensor per geom of :data:`SENSOR_GEOMS` in the template
    world (added to Newton's MjSpec before it is compiled; MuJoCo-Warp gets them too, unused)."""
    import mujoco
    from newton.solvers import SolverMuJoCo

    class SolverMuJoCoSensed(SolverMuJoCo):
        def _init_pairs(self, model, spec, shape_mapping, template_world):
            super()._init_pairs(model, spec, shape_mapping, template_world)
            labels = list(model.shape_label)
            names = {}
            for shape, geom in shape_mapping.items():
                leaf = labels[shape].rsplit("/", 1)[-1]
                if leaf in SENSOR_GEOMS and leaf not in names:
                    names[leaf] = geom
            missing = [g for g in SENSOR_GEOMS if g not in names]
            if missing:
                raise RuntimeError(f"MuJoCo C engine: geoms {missing} not found in the MuJoCo model")
            dataspec = (1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)) | (1 << int(mujoco.mjtConDataField.mjCONDATA_DIST))
            for leaf in SENSOR_GEOMS:
                spec.add_sensor(name=f"kresl_contact_{leaf}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                                objtype=mujoco.mjtObj.mjOBJ_GEOM, objname=names[leaf],
                                intprm=[dataspec, 1, 1])  # found + dist, nearest contact, one of them

    return SolverMuJoCoSensed


class MuJoCoCEngine:
    """Integrates every env of a SolverMuJoCo (built by :func:`solver_class`) with MuJoCo C.

    ``step()`` is the host call that replaces ``solver._mujoco_warp_step``; ``contacts`` is a Warp
    array (num_envs, len(SENSOR_GEOMS), 2) of the last step's sensor values (see the module doc)."""

    def __init__(self, solver, num_envs: int, dt: float, threads: int, collision: str = "libccd"):
        import mujoco
        from mujoco import rollout

        m = self.mj_model = solver.mj_model
        m.opt.timestep = float(dt)
        if collision not in ("libccd", "native"):
            raise ValueError(f"collision must be libccd or native, got {collision!r}")
        if collision == "libccd":  # C's own model only: MuJoCo-Warp's was built from it already
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
        self.dt = float(dt)
        self.num_envs = n = int(num_envs)
        self.threads = int(threads)
        d = solver.mjw_data
        if d.qpos.shape != (n, m.nq) or d.qvel.shape != (n, m.nv):
            raise RuntimeError(f"MuJoCo C engine: MuJoCo-Warp data of shape {d.qpos.shape} for {n} envs")
        if m.nu or m.na or m.nmocap or m.nplugin or m.nhistory:
            raise RuntimeError("MuJoCo C engine: the A1 model has no actuators, activations, mocap bodies or plugins")
        # zero-copy NumPy views of MuJoCo-Warp's per-env data (CPU device)
        self._qpos = d.qpos.numpy()
        self._qvel = d.qvel.numpy()
        self._qfrc = d.qfrc_applied.numpy()
        self._xfrc = d.xfrc_applied.numpy().reshape(n, -1)
        self._warm_f = d.qacc_warmstart.numpy()
        nq, nv = m.nq, m.nv
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._control_spec = int(mujoco.mjtState.mjSTATE_QFRC_APPLIED | mujoco.mjtState.mjSTATE_XFRC_APPLIED)
        nstate = mujoco.mj_stateSize(m, full)
        ncontrol = mujoco.mj_stateSize(m, self._control_spec)
        if nstate != 1 + nq + nv or ncontrol != nv + 6 * m.nbody:
            raise RuntimeError("MuJoCo C engine: unexpected MuJoCo state layout")
        self._qpos_cols = slice(1, 1 + nq)
        self._qvel_cols = slice(1 + nq, 1 + nq + nv)
        self._state = np.zeros((n, nstate))
        self._control = np.zeros((n, 1, ncontrol))
        self._out = np.zeros((n, 1, nstate))
        self._warm = np.zeros((n, nv))
        nsens = len(SENSOR_GEOMS) * SENSOR_WIDTH
        if m.nsensordata != nsens:
            raise RuntimeError(f"MuJoCo C engine: {m.nsensordata} sensor values, expected {nsens}")
        self._sensors = np.zeros((n, 1, nsens))
        self.contacts = wp.zeros((n, len(SENSOR_GEOMS), SENSOR_WIDTH), dtype=float, device="cpu")
        """Last step's contact sensors (num_envs, 9, [count, nearest distance])."""
        self._contacts = self.contacts.numpy().reshape(n, nsens)
        self._models = [m] * n
        self._datas = [mujoco.MjData(m) for _ in range(self.threads)]
        self._rollout = rollout.Rollout(nthread=self.threads if self.threads > 1 else 0)
        self._chunk = max(1, n // (self.threads * 4))

    def step(self) -> None:
        """One substep of every env (host call; reads and writes MuJoCo-Warp's data arrays)."""
        s = self._state
        s[:, self._qpos_cols] = self._qpos
        s[:, self._qvel_cols] = self._qvel
        c = self._control[:, 0]
        nv = self._qvel.shape[1]
        c[:, :nv] = self._qfrc
        c[:, nv:] = self._xfrc
        self._warm[:] = self._warm_f
        self._rollout.rollout(self._models, self._datas, s, self._control, control_spec=self._control_spec,
                              nstep=1, initial_warmstart=self._warm, state=self._out, sensordata=self._sensors,
                              chunk_size=self._chunk, skip_checks=True)
        out = self._out[:, 0]
        qvel_out = out[:, self._qvel_cols]
        self._warm_f[:] = (qvel_out - self._qvel) / self.dt
        self._qpos[:] = out[:, self._qpos_cols]
        self._qvel[:] = qvel_out
        self._contacts[:] = self._sensors[:, 0]
