"""Terrains: geometry measured from exported meshes, joint limits in the Newton/MuJoCo model, the
heightfield convention by dropping spheres on it, the training mix, and the CLI's bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
import warp as wp
from typer.testing import CliRunner

from kresl_warp.errors import BadInput
from kresl_warp.cli.terrain import terrain_app
from kresl_warp.terrains import TERRAINS, make_terrain
from kresl_warp.terrains.heightgrid import HeightGrid
from kresl_warp.terrains.training_mix import BUMPS, PERLIN, RAMPS

runner = CliRunner()


# -- helpers ------------------------------------------------------------------------------------
def _export(tmp_path, name: str, suffix: str, *sets: str) -> trimesh.Trimesh:
    """Run ``kresl terrain export`` and load the file back as one mesh."""
    out = tmp_path / f"{name}{suffix}"
    args = ["export", name, "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    r = runner.invoke(terrain_app, args)
    assert r.exit_code == 0, r.output
    mesh = trimesh.load(out, force="mesh", process=False)
    assert len(mesh.faces) > 0
    return mesh


def _upward_faces(mesh: trimesh.Trimesh, max_slope_deg: float = 60.0) -> np.ndarray:
    """Indices of faces whose normal is within ``max_slope_deg`` of +z."""
    return np.flatnonzero(mesh.face_normals[:, 2] > math.cos(math.radians(max_slope_deg)))


def _slopes_deg(mesh: trimesh.Trimesh, faces: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(mesh.face_normals[faces, 2], -1.0, 1.0)))


def _tilt_deg(body_q_row: np.ndarray) -> float:
    """Angle between a body's z axis and world z [deg]."""
    z = wp.quat_rotate(wp.quat(*[float(v) for v in body_q_row[3:7]]), wp.vec3(0.0, 0.0, 1.0))
    return math.degrees(math.acos(min(1.0, float(z[2]))))


def _sphere(builder, xyz, radius: float) -> int:
    """A free sphere with a small contact gap, as robot feet should have (see HeightGrid.add_to)."""
    cfg = builder.default_shape_cfg.copy()
    cfg.gap = FOOT_GAP
    body = builder.add_body(xform=wp.transform(wp.vec3(*[float(v) for v in xyz]), wp.quat_identity()))
    builder.add_shape_sphere(body, radius=radius, cfg=cfg)
    return body


FOOT_GAP = 0.01
"""Contact gap of the test spheres [m]."""


def _model(terrain, extra=None, worlds: int = 1):
    """Finalize a CPU model: ``terrain``'s static ground plus ``worlds`` copies of its bodies."""
    import newton

    template = newton.ModelBuilder()
    if extra is not None:
        extra(template)
    terrain.add_bodies(template)
    builder = newton.ModelBuilder()
    terrain.add_static(builder)
    builder.replicate(template, worlds)
    return builder.finalize(device="cpu")


# -- registry -----------------------------------------------------------------------------------
def test_registry_has_every_terrain():
    for name in ("flat", "bumps", "perlin", "sinusoidal", "stairs", "seesaw", "tabletop", "training_mix"):
        t = make_terrain(name)
        assert t.name == name and isinstance(t, TERRAINS[name])
        sp = t.spawn_points()
        assert sp.ndim == 2 and sp.shape[1] == 3 and len(sp) >= 4
        np.testing.assert_allclose(sp[:, 2], t.height_at(sp[:, :2]), atol=1e-9)
        x0, x1, y0, y1 = t.bounds()
        assert np.all((sp[:, 0] > x0) & (sp[:, 0] < x1) & (sp[:, 1] > y0) & (sp[:, 1] < y1))


def test_overrides_are_typed():
    t = make_terrain("stairs", {"rise": "0.05", "steps": "3"})
    assert t.params.rise == 0.05 and isinstance(t.params.steps, int) and t.params.steps == 3
    assert make_terrain("stairs", {"steps": "4.0"}).params.steps == 4


@pytest.mark.parametrize(
    "name, overrides, needle",
    [
        ("nope", None, "unknown terrain"),
        ("stairs", {"height": "1"}, "has no parameter 'height'"),
        ("stairs", {"rise": "abc"}, "needs a number"),
        ("stairs", {"rise": "nan"}, "finite"),
        ("stairs", {"steps": "2.5"}, "needs an integer"),
        ("stairs", {"rise": "-0.04"}, "must be > 0"),
    ],
)
def test_make_terrain_bad_input(name, overrides, needle):
    with pytest.raises(BadInput, match=needle):
        make_terrain(name, overrides)


# -- geometry from the exported meshes -----------------------------------------------------------
@pytest.mark.parametrize("rise", [None, "0.05"])
def test_stairs_rise_from_export(tmp_path, rise):
    sets = [f"rise={rise}"] if rise else []
    mesh = _export(tmp_path, "stairs", ".obj", *sets)
    flat = np.flatnonzero(mesh.face_normals[:, 2] > 0.999)
    levels = np.unique(np.round(mesh.triangles_center[flat, 2], 5))
    steps = TERRAINS["stairs"].Params().steps
    assert len(levels) == steps + 1  # ground + one tread per level
    want = float(rise) if rise else 0.040
    np.testing.assert_allclose(np.diff(levels), want, atol=1e-3)
    assert levels[0] == pytest.approx(0.0, abs=1e-6)


def test_sinusoid_steepest_slope_from_export(tmp_path):
    mesh = _export(tmp_path, "sinusoidal", ".stl")
    slopes = _slopes_deg(mesh, _upward_faces(mesh))
    assert slopes.max() == pytest.approx(11.5, abs=0.5)
    t = make_terrain("sinusoidal")
    # the continuous surface's steepest slope, A * 2 pi / wavelength, is the same to 0.5 deg
    k = 2.0 * math.pi / t.params.wavelength
    assert math.degrees(math.atan(t.amplitude * k)) == pytest.approx(11.5, abs=0.5)


def test_bumps_span_from_export(tmp_path):
    mesh = _export(tmp_path, "bumps", ".glb")
    top = _upward_faces(mesh)
    z = mesh.vertices[np.unique(mesh.faces[top]), 2]
    t = make_terrain("bumps")
    r = t.perturbation_range  # the course's range, in the paper's [3, 4.5] cm
    assert 0.03 <= r <= 0.045
    assert z.min() >= -1e-4 and z.max() <= r + 1e-4
    assert z.min() <= 0.0005 and z.max() >= r - 0.0005  # the whole span [0, r] is used
    # cells: uniform heights spread over the span, not clustered
    assert np.std(t.grid.z) == pytest.approx(r / math.sqrt(12.0), rel=0.1)
    # another seed, another range
    ranges = {round(make_terrain("bumps", {"seed": str(k)}).perturbation_range, 6) for k in range(5)}
    assert len(ranges) == 5 and min(ranges) >= 0.03 and max(ranges) <= 0.045


def test_seesaw_plank_at_its_6_degree_stop_in_export(tmp_path):
    mesh = _export(tmp_path, "seesaw", ".ply")
    slopes = _slopes_deg(mesh, _upward_faces(mesh, 30.0))
    assert slopes.max() == pytest.approx(6.0, abs=0.5)  # the plank rests on its limit


def test_exported_heightfield_is_closed():
    m = make_terrain("perlin", {"size_x": "2", "size_y": "1"}).mesh()
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0


# -- heightfield convention, by dropping spheres ---------------------------------------------
def _convention_grids() -> tuple[HeightGrid, HeightGrid]:
    """(a) plateaus: +0.1 m for x > 0, +0.05 m for y > 0, on a non-square grid off the origin;
    (b) one 1 m cell with only its (+x, -y) corner raised, to see which diagonal splits the cell:
    split along (r, c)-(r+1, c+1) (MuJoCo's) its (-x, +y) half is a flat triangle at z = 0."""

    def plateaus(gx, gy):
        return 0.2 + 0.1 * (gx > 1.05) + 0.05 * (gy > 0.55)

    a = HeightGrid.from_function(plateaus, -1.0, 3.0, -0.5, 1.5, 0.1)  # 41 columns (x), 21 rows (y)
    b = HeightGrid(np.array([[0.0, 0.5], [0.0, 0.0]]), x0=5.0, y0=5.0, dx=1.0)
    return a, b


DROPS = [(2.0, 0.0), (0.0, 0.0), (2.0, 1.0), (0.0, 1.0), (5.2, 5.7)]
"""Sphere start points (x, y): four plateaus of grid (a), the flat triangle of grid (b)."""


def test_heightgrid_sample_matches_convention():
    a, b = _convention_grids()
    np.testing.assert_allclose(a.sample(np.array(DROPS[:4])), [0.3, 0.2, 0.35, 0.25], atol=1e-9)
    # MuJoCo splits a cell along (r, c)-(r+1, c+1): (0.2, 0.7) lies on the flat triangle (the other
    # split would put it at 0.1 m), (0.7, 0.2) on the tilted one, z = 0.5 (u - v)
    assert b.sample(np.array([[5.2, 5.7]]))[0] == pytest.approx(0.0)
    assert b.sample(np.array([[5.7, 5.2]]))[0] == pytest.approx(0.25)
    # linear functions are reproduced exactly by any split
    lin = HeightGrid.from_function(lambda x, y: 0.1 * x - 0.2 * y + 1.0, 0.0, 1.0, 0.0, 2.0, 0.25)
    pts = np.random.default_rng(0).uniform([0.0, 0.0], [1.0, 2.0], size=(50, 2))
    np.testing.assert_allclose(lin.sample(pts), 0.1 * pts[:, 0] - 0.2 * pts[:, 1] + 1.0, atol=1e-12)


@pytest.mark.filterwarnings("ignore:Heightfield-vs-heightfield")
def test_sphere_rests_on_heightfield(device):
    """Spheres dropped through SolverMuJoCo (MuJoCo Warp, default MuJoCo contacts) rest at
    height + radius: rows run along y, columns along x, the field centred on its shape origin."""
    import newton

    wp.config.log_level = wp.LOG_WARNING
    r = 0.05
    a, b = _convention_grids()
    builder = newton.ModelBuilder()
    a.add_to(builder, "plateaus")
    b.add_to(builder, "one_cell")
    expected = np.concatenate([a.sample(np.array(DROPS[:4])), b.sample(np.array(DROPS[4:]))]) + r
    for (x, y), z in zip(DROPS, expected, strict=True):
        _sphere(builder, (x, y, z + 0.01), r)
    model = builder.finalize(device=device)
    solver = newton.solvers.SolverMuJoCo(model)
    s0, s1, control = model.state(), model.state(), model.control()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    for _ in range(100):
        solver.step(s0, s1, control, None, 0.005)
        s0, s1 = s1, s0
    q = s0.body_q.numpy()
    np.testing.assert_allclose(q[:, :2], np.array(DROPS), atol=2e-3)
    np.testing.assert_allclose(q[:, 2], expected, atol=2e-3)


@pytest.mark.parametrize("name, xy", [("bumps", None), ("sinusoidal", (-2.0, 0.3)), ("stairs", (0.0, 0.2))])
def test_sphere_rests_on_terrain_ground(name, xy):
    """A foot-sized sphere on each terrain's static ground (as ``add_static`` builds it) rests at
    ``height_at + r``: on a bump cell's flat top, a sinusoid crest, the stairs' landing."""
    import newton

    wp.config.log_level = wp.LOG_WARNING
    t = make_terrain(name)
    r = 0.02
    if xy is None:  # centre of the flat 2x2-sample top of a bump cell
        p = t.params
        xy = (-0.5 * p.size_x + 10.25 * p.cell_size, -0.5 * p.size_y + 40.25 * p.cell_size)
    ground = float(t.height_at(np.array([xy]))[0])

    def sphere(b):
        _sphere(b, (xy[0], xy[1], ground + r + 0.005), r)

    model = _model(t, extra=sphere)
    solver = newton.solvers.SolverMuJoCo(model, use_mujoco_cpu=True)
    s0, s1, control = model.state(), model.state(), model.control()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    for _ in range(200):
        solver.step(s0, s1, control, None, 0.0025)
        s0, s1 = s1, s0
    z = float(s0.body_q.numpy()[0, 2])
    assert z == pytest.approx(ground + r, abs=1.5e-3)


# -- moving parts: joint limits in the model and in MuJoCo ------------------------------------
def test_seesaw_and_tabletop_limits_in_model():
    import mujoco
    import newton

    seesaw, tabletop = make_terrain("seesaw"), make_terrain("tabletop")
    for t, n_dof, limit in ((seesaw, 1, 6.0), (tabletop, 2, 5.0)):
        model = _model(t, worlds=2)
        assert model.joint_count == 2 and model.body_count == 2  # one part + joint per world
        np.testing.assert_allclose(np.degrees(model.joint_limit_lower.numpy()), -limit, atol=1e-4)
        np.testing.assert_allclose(np.degrees(model.joint_limit_upper.numpy()), limit, atol=1e-4)
        assert model.joint_dof_count == 2 * n_dof
        solver = newton.solvers.SolverMuJoCo(_model(t), use_mujoco_cpu=True)
        mj = solver.mj_model
        hinges = [j for j in range(mj.njnt) if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        assert len(hinges) == n_dof
        for j in hinges:
            assert mj.jnt_limited[j]
            np.testing.assert_allclose(np.degrees(mj.jnt_range[j]), [-limit, limit], atol=1e-4)
            np.testing.assert_allclose(mj.jnt_solref[j], [0.02, 1.0], atol=2e-3)
    assert model.joint_type.numpy()[0] == newton.JointType.D6
    # the seesaw starts on its limit, -x end down
    m = _model(seesaw)
    assert math.degrees(m.joint_q.numpy()[0]) == pytest.approx(-6.0)


@pytest.mark.parametrize(
    "name, torque, stop",
    [
        ("seesaw", [-60.0], 6.0),  # pressed further into the limit it starts on
        ("seesaw", [150.0], 6.0),  # swung over to the other limit
        ("tabletop", [300.0, 0.0], 5.0),  # about x: joint limit
        ("tabletop", [0.0, -300.0], 5.0),  # about y: joint limit
        ("tabletop", [300.0, 300.0], None),  # diagonal: a corner meets the ground first
    ],
)
def test_moving_parts_stop_at_their_limit(name, torque, stop):
    import newton

    wp.config.log_level = wp.LOG_WARNING
    model = _model(make_terrain(name))
    solver = newton.solvers.SolverMuJoCo(model, use_mujoco_cpu=True)
    s0, s1, control = model.state(), model.state(), model.control()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    control.joint_f.assign(np.asarray(torque, dtype=np.float32))
    tilts = []
    for _ in range(600):
        solver.step(s0, s1, control, None, 0.0025)
        s0, s1 = s1, s0
        tilts.append(_tilt_deg(s0.body_q.numpy()[0]))
    if stop is None:
        assert max(tilts) < 5.0 and tilts[-1] > 3.0
    else:
        assert tilts[-1] == pytest.approx(stop, abs=0.1)
        assert max(tilts) < stop + 1.0


# -- the training mix ---------------------------------------------------------------------------
def test_training_mix_tiles():
    import newton

    mix = make_terrain(
        "training_mix", {"tiles_x": "4", "tiles_y": "4", "tile_size": "2", "edge_blend": "0.5"}
    )
    kinds = mix.tile_kinds
    assert (kinds == BUMPS).sum() == 12 and (kinds == PERLIN).sum() == 4
    rng = np.random.default_rng(0)
    tiles = mix.sample_tiles(20000, rng)
    assert np.mean(kinds[tiles] == BUMPS) == pytest.approx(0.75, abs=0.02)
    origins = mix.tile_origins(64, rng)
    assert origins.shape == (64, 3)
    np.testing.assert_allclose(origins[:, 2], mix.height_at(origins[:, :2]))
    assert np.all(mix.tile_of(origins[:, :2]) == mix.tile_of(origins[:, :2] + 0.9))  # centres
    # each tile shows its kind: bumps in [0, r] with the tile's own r in [3, 4.5] cm, Perlin in
    # [0, amplitude]
    g = mix.grid
    gx, gy = np.meshgrid(g.x0 + g.dx * np.arange(g.ncol), g.y0 + g.dx * np.arange(g.nrow))
    tile = mix.tile_of(np.column_stack([gx.ravel(), gy.ravel()]))
    z = g.z.ravel()
    ranges = mix.bump_ranges
    assert ranges.min() >= 0.03 and ranges.max() <= 0.045 and np.ptp(ranges) > 0.005
    for t in np.flatnonzero(kinds == BUMPS):
        zt = z[tile == t]
        assert zt.min() >= 0.0 and zt.max() <= ranges[t] + 1e-9 and zt.max() >= 0.9 * ranges[t]
    zp = z[kinds[tile] == PERLIN]
    assert zp.min() >= 0.0 and zp.max() <= mix.params.perlin_amplitude + 1e-9
    assert zp.max() >= 0.5 * mix.params.perlin_amplitude
    # no wall where tiles meet: neighbouring grid points differ by at most one bump, and a Perlin
    # tile's border row lies at the ground level
    assert max(np.abs(np.diff(g.z, axis=0)).max(), np.abs(np.diff(g.z, axis=1)).max()) <= 0.045 + 1e-9
    border = np.isclose(np.mod(gx.ravel() + 4.0, 2.0), 0.0) & (kinds[tile] == PERLIN)
    assert border.any() and np.abs(z[border]).max() < 1e-9
    # one global heightfield + the backstop plane, shared by all worlds
    b = newton.ModelBuilder()
    mix.add_static(b)
    assert [int(t) for t in b.shape_type] == [int(newton.GeoType.PLANE), int(newton.GeoType.HFIELD)]
    assert all(w == -1 for w in b.shape_world) and all(bd == -1 for bd in b.shape_body)


def test_training_mix_ramps():
    """Ramps tiles: their share of tiles and of episodes, and each plank measured on the ground
    itself: a lip in range at both ends, no incline steeper than the limit, sides that drop to
    the floor, a clear spawn point at the tile centre."""
    from kresl_warp.envs.episode import SpawnPlan

    paper = make_terrain("training_mix", {"tiles_x": "4", "tiles_y": "4"})
    assert paper.params.ramps_fraction == 0.0 and not np.any(paper.tile_kinds == RAMPS)
    mix = make_terrain("training_mix", {"tiles_x": "4", "tiles_y": "4", "ramps_fraction": "0.25"})
    p, kinds = mix.params, mix.tile_kinds
    assert (kinds == RAMPS).sum() == 4 and (kinds == BUMPS).sum() == 9 and (kinds == PERLIN).sum() == 3
    tiles = mix.sample_tiles(40000, np.random.default_rng(0))
    assert np.mean(kinds[tiles] == RAMPS) == pytest.approx(0.25, abs=0.01)
    assert np.mean(kinds[tiles] == BUMPS) == pytest.approx(0.75 * 0.75, abs=0.01)
    plan = SpawnPlan.for_terrain(mix)  # the device sampler draws with the same shares
    assert plan.frac_a == pytest.approx(mix.bumps_share) and set(kinds[plan.pool_b]) == {PERLIN, RAMPS}

    ramps = mix.ramps
    assert len(ramps) == 4 * p.ramps_per_tile and set(ramps[:, 0].astype(int)) == set(np.flatnonzero(kinds == RAMPS))
    centres = mix.tile_centres
    tan_max = math.tan(math.radians(p.ramp_slope_max_deg))
    for tile, cx, cy, heading, length, width, lip, slope in ramps:
        axis, side = np.array([math.cos(heading), math.sin(heading)]), np.array([-math.sin(heading), math.cos(heading)])
        c = np.array([cx, cy])
        # both ends: floor just outside, a lip in [lip_min, lip_max] just inside
        for sgn in (-1.0, 1.0):
            inside = mix.height_at((c + sgn * (0.5 * length - 0.06) * axis)[None])[0]
            outside = mix.height_at((c + sgn * (0.5 * length + 0.06) * axis)[None])[0]
            assert outside == pytest.approx(0.0, abs=1e-9)
            assert p.ramp_lip_min - 1e-9 <= inside - 0.06 * math.tan(slope) <= p.ramp_lip_max + 0.01
        # along the axis no steeper than the limit (between grid points, half a metre in from the ends)
        u = np.linspace(-0.5 * length + 0.1, 0.5 * length - 0.1, 200)
        h = mix.height_at(c + u[:, None] * axis)
        assert np.all(np.abs(np.diff(h) / np.diff(u)) <= tan_max + 0.05)
        assert h.max() <= p.ramp_lip_max + tan_max * 0.5 * p.ramp_length_max + 1e-9
        # a side drop: the floor (or another plank) beside it
        beside = mix.height_at((c + (0.5 * width + 0.08) * side)[None])[0]
        assert beside < mix.height_at(c[None])[0] - 0.01
        # inside its tile, clear of the tile centre
        assert mix.tile_of(c[None])[0] == tile
        assert np.linalg.norm(c - centres[int(tile), :2]) - 0.5 * length >= p.ramp_clear_radius - 1e-9
    assert np.all(centres[kinds == RAMPS, 2] == 0.0)
    with pytest.raises(BadInput, match="does not fit"):
        make_terrain("training_mix", {"ramps_fraction": "0.25", "tile_size": "4"})


# -- CLI ------------------------------------------------------------------------------------------
def test_cli_list_and_show(tmp_path):
    r = runner.invoke(terrain_app, ["list"])
    assert r.exit_code == 0, r.output
    for name in TERRAINS:
        assert name in r.output
    out = tmp_path / "stairs.png"
    r = runner.invoke(terrain_app, ["show", "stairs", "--out", str(out), "--set", "steps=3"])
    assert r.exit_code == 0, r.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_registered_in_kresl():
    from kresl_warp.cli.app import app

    r = runner.invoke(app, ["terrain", "list"])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(
    "args, needle",
    [
        (["show", "nope"], "unknown terrain 'nope'"),
        (["export", "nope"], "unknown terrain 'nope'"),
        (["show", "stairs", "--set", "height=1"], "has no parameter 'height'"),
        (["export", "seesaw", "--set", "tilt=3"], "has no parameter 'tilt'"),
        (["show", "stairs", "--set", "rise=abc"], "rise needs a number"),
        (["export", "bumps", "--set", "seed=x"], "seed needs an integer"),
        (["export", "stairs", "--set", "rise"], "expects key=value"),
        (["export", "stairs", "--set", "rise=-1"], "rise must be > 0"),
    ],
)
def test_cli_bad_input(tmp_path, args, needle):
    suffix = ".png" if args[0] == "show" else ".obj"
    out = tmp_path / f"x{suffix}"
    r = runner.invoke(terrain_app, [*args, "--out", str(out)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.output
    assert not out.exists()


def test_cli_bad_output_suffix(tmp_path):
    r = runner.invoke(terrain_app, ["export", "flat", "--out", str(tmp_path / "x.dae")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1
