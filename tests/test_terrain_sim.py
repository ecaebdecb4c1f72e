"""The A1 on every terrain (issue 4): dropped under the standing PD it rests on the surface (no foot
more than 5 mm below it, no fall-through, no NaN, no blow-up); standing on one end of the seesaw
tips the plank to its 6 deg limit; standing off-centre on the tabletop tilts the plate toward it.

Each course is simulated once (cached) and the tests read the settled state. Foot heights come
from Newton's ``body_q`` (calf body + (0, 0, -0.2)), the surface from ``terrain.height_at`` for
static ground and from the plank/plate's actual pose for the moving parts.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
import warp as wp

from kresl_warp.config import SimConfig
from kresl_warp.sim import World
from kresl_warp.terrains import TERRAINS, make_terrain
from kresl_warp.terrains.base import box_top_height
from kresl_warp.terrains.heightgrid import HeightGrid

FOOT_R = 0.02
"""Foot sphere radius [m] (a1.xml)."""
CALF_TO_FOOT = np.array([0.0, 0.0, -0.2])
"""Foot sphere centre in the calf frame [m] (a1.xml)."""
ROBOT_BODIES = 13
"""Bodies of one A1; a course's moving part follows them in each world."""
ROBOT_Q = 19
"""Joint coordinates of one A1 (free joint 7 + 12 legs); a moving part's joint follows."""
DROP = 0.30
"""Trunk start height above the highest ground under the hips [m]."""
SETTLE_STEPS = 300
"""Control steps simulated (1.5 s at 200 Hz)."""
MAX_SINK = 0.005
"""Largest accepted depth of a foot below the surface at rest [m] (issue 4)."""
HIPS = np.array([[0.183, -0.13], [0.183, 0.13], [-0.183, -0.13], [-0.183, 0.13]])
"""Hip/foot footprint of the standing A1 in the trunk frame (x, y) [m]."""


# -- geometry ------------------------------------------------------------------------------------
def _rot(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions (x, y, z, w). Shape: (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _body_q(world: World) -> np.ndarray:
    """Body poses per env, (num_envs, bodies_per_env, 7): position, quaternion xyzw."""
    return world.state_0.body_q.numpy().reshape(world.num_envs, world.bodies_per_env, 7).astype(np.float64)


def _calf_index(world: World) -> list[int]:
    labels = list(world.model.body_label)[: world.bodies_per_env]
    calves = [i for i, lbl in enumerate(labels) if lbl.endswith("_calf")]
    assert len(calves) == 4 and [labels[i].rsplit("/", 1)[-1] for i in calves] == [
        "FR_calf", "FL_calf", "RR_calf", "RL_calf"
    ]
    return calves


def _feet(world: World) -> np.ndarray:
    """Foot sphere centres in the world, (num_envs, 4, 3), legs FR, FL, RR, RL."""
    bq = _body_q(world)[:, _calf_index(world)]
    return bq[..., :3] + _rot(bq[..., 3:7]) @ CALF_TO_FOOT


def _surface(terrain, world: World, xy: np.ndarray) -> np.ndarray:
    """Ground height under planar points, per env; the moving part (plank, plate) at its actual pose.

    Args:
        xy: points [m]. Shape: (num_envs, M, 2).
    Returns:
        heights [m]. Shape: (num_envs, M).
    """
    n, m = xy.shape[:2]
    if world.bodies_per_env == ROBOT_BODIES:  # static ground only
        return terrain.height_at(xy.reshape(-1, 2)).reshape(n, m)
    part = _body_q(world)[:, ROBOT_BODIES]
    out = np.empty((n, m))
    for e in range(n):
        top = box_top_height(xy[e], part[e, :3], terrain.half_extents, _rot(part[e, 3:7]))
        out[e] = np.maximum(top, 0.0)  # the ground plane beside and under the part
    return out


def _clearance(terrain, world: World) -> np.ndarray:
    """Height of each foot sphere's bottom above the surface under its centre [m], (num_envs, 4).
    Negative: the foot is below the surface (sunk into the soft contact)."""
    feet = _feet(world)
    return feet[..., 2] - FOOT_R - _surface(terrain, world, feet[..., :2])


def _part_q(world: World) -> np.ndarray:
    """Joint coordinates of each world's moving part (after the robot's 19), (num_envs, nq_world - 19)."""
    return world.state_0.joint_q.numpy().reshape(world.num_envs, world.nq_world)[:, ROBOT_Q:].astype(np.float64)


# -- the cached drops ----------------------------------------------------------------------------
def _placements(name: str, terrain) -> tuple[np.ndarray, np.ndarray]:
    """Start (x, y) and yaw per env: the course's spawn points, plus points on its feature."""
    sp = terrain.spawn_points()[:, :2]
    quarter = 0.5 * math.pi * np.arange(4)
    if name == "sinusoidal":
        p = terrain.params
        x0 = -0.5 * p.periods * p.wavelength
        # two spawn points; the steepest flank of the first wave (11.5 deg), facing down it; its
        # crest. (Under the standing PD alone an A1 dropped across an 11.5 deg slope rolls over, and
        # one facing up it sits back on its rear feet, on a box slope just as on the heightfield:
        # PD posture, not contact, so those drops would not test the ground.)
        xy = np.array([sp[0], sp[1], [x0 + 0.25 * p.wavelength, -0.5], [x0 + 0.5 * p.wavelength, 0.5]])
        return xy, np.array([0.0, 0.5 * math.pi, math.pi, 0.5 * math.pi])
    if name == "stairs":
        p = terrain.params
        # two spawn points, the top landing, astride the riser from level 2 to level 3
        riser = 0.5 * p.landing + (p.steps - 3) * p.run
        xy = np.array([sp[0], sp[3], [0.0, 0.4], [-riser, -0.4]])
        return xy, np.array([0.0, 0.5 * math.pi, math.pi, 0.0])
    if name == "seesaw":
        # a spawn point; on the lowered -x half (presses the plank into its rest limit); on the
        # raised +x half (tips it over to the other limit); another spawn point
        xy = np.array([sp[0], [-0.8, 0.1], [0.8, -0.1], sp[3]])
        return xy, np.zeros(4)
    if name == "tabletop":
        return sp.copy(), np.zeros(4)  # half way to each edge: -x, +x, -y, +y
    return sp.copy(), quarter


@dataclass
class Drop:
    terrain: object
    world: World
    xy: np.ndarray
    min_clearance: np.ndarray
    """Lowest foot clearance seen during the whole drop, per env [m]."""
    min_trunk: np.ndarray
    """Lowest trunk origin height above the surface under it during the drop, per env [m]."""
    part_q_start: np.ndarray


@functools.lru_cache(maxsize=None)
def _drop(name: str, device: str) -> Drop:
    """Drop one A1 per env on course ``name`` (4 envs) and simulate 1.5 s under the standing PD."""
    wp.config.log_level = wp.LOG_WARNING
    terrain = make_terrain(name)
    xy, yaw = _placements(name, terrain)
    n = len(xy)
    world = World(SimConfig(num_envs=n, device=device), terrain=terrain)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    hips = xy[:, None, :] + np.stack([c * HIPS[:, 0] - s * HIPS[:, 1], s * HIPS[:, 0] + c * HIPS[:, 1]], -1)
    ground = np.maximum(terrain.height_at(hips.reshape(-1, 2)).reshape(n, 4).max(axis=1), 0.0)
    world.set_start(np.column_stack([xy, ground + DROP]), yaw)
    world.reset()
    part0 = _part_q(world)
    min_clear = np.full(n, np.inf)
    min_trunk = np.full(n, np.inf)
    for i in range(SETTLE_STEPS):
        world.step()
        if i % 10 == 9:
            min_clear = np.minimum(min_clear, _clearance(terrain, world).min(axis=1))
            root = world.numpy_state()["root_pos"].astype(np.float64)
            min_trunk = np.minimum(min_trunk, root[:, 2] - _surface(terrain, world, root[:, None, :2])[:, 0])
    return Drop(terrain, world, xy, min_clear, min_trunk, part0)


# -- the tests -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(TERRAINS))
def test_a1_rests_on_terrain(name, device):
    """Dropped from 0.30 m on each course, the standing A1 rests on the surface after 1.5 s."""
    d = _drop(name, device)
    w = d.world
    q = w.state_0.joint_q.numpy()
    qd = w.state_0.joint_qd.numpy()
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(w.state_0.body_q.numpy()))
    assert w.blowup_count.numpy().sum() == 0
    clear = _clearance(d.terrain, w)
    # no foot below the surface by more than 5 mm, at rest
    assert clear.min() > -MAX_SINK, f"{name}: foot {1e3 * -clear.min():.2f} mm below the surface"
    # every foot on the ground (MuJoCo contact within 2 mm), nothing else touching
    assert w.foot_contact.numpy().all(), w.foot_contact.numpy()
    assert not w.body_contact.numpy().any()
    # no fall-through at any time: feet never deep in the ground, trunk always well above it
    assert d.min_clearance.min() > -0.02, d.min_clearance
    assert d.min_trunk.min() > 0.15, d.min_trunk
    # at rest, standing (trunk origin ~0.26 m above the ground under it), where it was dropped
    s = w.numpy_state()
    root = s["root_pos"].astype(np.float64)
    height = root[:, 2] - _surface(d.terrain, w, root[:, None, :2])[:, 0]
    assert np.all((height > 0.2) & (height < 0.32)), height
    assert np.all(np.linalg.norm(root[:, :2] - d.xy, axis=1) < 0.1)
    assert np.all(np.linalg.norm(s["root_linvel"], axis=1) < 0.05)
    assert np.all(np.linalg.norm(s["root_angvel"], axis=1) < 0.2)


def test_seesaw_tips_to_its_limit_under_a_robot(device):
    """The plank starts on its -6 deg limit (-x end down). A robot on the raised +x half tips it over
    to +6 deg; a robot on the lowered half, or none on the plank, leaves it on -6 deg."""
    d = _drop("seesaw", device)
    limit = d.terrain.limit
    assert d.part_q_start.ravel() == pytest.approx(-limit, abs=1e-6)
    angle = np.degrees(_part_q(d.world)[:, 0])
    # env 0, 3: on the ground before the plank; env 1: on the low half; env 2: on the high half
    np.testing.assert_allclose(angle[[0, 1, 3]], -6.0, atol=0.1)
    assert angle[2] == pytest.approx(6.0, abs=0.1)
    # the plank's pose agrees: its +x end is now the low one
    part = _body_q(d.world)[2, ROBOT_BODIES]
    x_axis = _rot(part[3:7]) @ np.array([1.0, 0.0, 0.0])
    assert math.degrees(math.asin(-x_axis[2])) == pytest.approx(6.0, abs=0.1)


def test_tabletop_tilts_toward_the_robot(device):
    """A robot half way to an edge tips the plate toward itself to the 5 deg limit: joint 0 turns
    about x (positive lowers -y), joint 1 about y (positive lowers +x); the other axis stays level."""
    d = _drop("tabletop", device)
    assert np.all(d.part_q_start == 0.0)
    ang = np.degrees(_part_q(d.world))  # (4, 2): about x, about y
    limit = math.degrees(d.terrain.limit)
    for e, (x, y) in enumerate(d.xy):
        about_x, about_y = ang[e]
        if abs(x) > abs(y):  # robot on the x axis: tips about y, toward sign(x)
            assert about_y == pytest.approx(math.copysign(limit, x), abs=0.1), (e, ang[e])
            assert abs(about_x) < 0.5, (e, ang[e])
        else:  # robot on the y axis: tips about x, lowering the sign(y) side
            assert about_x == pytest.approx(math.copysign(limit, -y), abs=0.1), (e, ang[e])
            assert abs(about_y) < 0.5, (e, ang[e])
    # the plate's surface under the robot is lower than the opposite point
    top = _surface(d.terrain, d.world, np.stack([d.xy, -d.xy], axis=1))
    assert np.all(top[:, 0] < top[:, 1] - 0.1), top


# -- the triangulation the heights are measured against --------------------------------------------
def test_heightgrid_split_is_mujocos(device):
    """Spheres on vertical slides (no rolling) rest on a twisted heightfield where ``HeightGrid.sample``
    says: MuJoCo splits each cell along (r, c)-(r+1, c+1), the diagonal the heights above assume."""
    import newton

    wp.config.log_level = wp.LOG_WARNING
    grid = HeightGrid(np.array([[0.0, 0.3, 0.0], [0.2, 0.0, 0.1], [0.0, 0.05, 0.0]]), x0=0.0, y0=0.0, dx=1.0)
    pts = np.array([[0.3, 0.6], [0.6, 0.3], [1.3, 0.6], [1.6, 0.3], [0.3, 1.6], [0.6, 1.3], [1.3, 1.6], [1.6, 1.3]])
    r = 0.02
    builder = newton.ModelBuilder()
    grid.add_to(builder, "twisted")
    cfg = builder.default_shape_cfg.copy()
    cfg.gap = 0.01
    for x, y in pts:
        start = wp.transform(wp.vec3(float(x), float(y), 0.4), wp.quat_identity())
        body = builder.add_link(xform=start)
        builder.add_shape_sphere(body, radius=r, cfg=cfg)
        j = builder.add_joint_prismatic(parent=-1, child=body, axis=(0.0, 0.0, 1.0), parent_xform=start)
        builder.add_articulation([j])
    model = builder.finalize(device=device)
    solver = newton.solvers.SolverMuJoCo(model)
    s0, s1, control = model.state(), model.state(), model.control()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    for _ in range(400):
        solver.step(s0, s1, control, None, 0.002)
        s0, s1 = s1, s0
    z = s0.body_q.numpy()[:, 2].astype(np.float64)
    # a sphere on a facet of slope t rests with its centre r / cos(t) above the facet under it
    eps = 1e-4
    gx = (grid.sample(pts + [eps, 0.0]) - grid.sample(pts - [eps, 0.0])) / (2 * eps)
    gy = (grid.sample(pts + [0.0, eps]) - grid.sample(pts - [0.0, eps])) / (2 * eps)
    expected = grid.sample(pts) + r * np.sqrt(1.0 + gx**2 + gy**2)
    np.testing.assert_allclose(z, expected, atol=1.5e-3)
    # the other diagonal would put these points 3 to 15 cm higher or lower
    other = HeightGrid(grid.z[::-1, :].copy(), 0.0, 0.0, 1.0).sample(pts * [1.0, -1.0] + [0.0, 2.0])
    assert np.abs(other - grid.sample(pts)).min() > 0.03
