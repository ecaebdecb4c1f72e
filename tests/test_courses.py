"""Several courses in one world (``CourseSet``, what ``kresl eval --together`` builds): each course
keeps its own ground at its origin, robots on it move as on the course alone, and the evaluation
of all courses and controllers in shared worlds equals one world per terrain and controller."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from kresl_warp.cli.app import app
from kresl_warp.config import SimConfig
from kresl_warp.sim import World
from kresl_warp.terrains.courses import CourseSet
from kresl_warp.terrains.registry import make_terrain

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("tabletop", "seesaw", "sinusoidal", "stairs", "flat")


def test_layout_keeps_every_reach_apart_and_heights_follow_the_courses():
    """Each course's reach (its bounds or a wider box) lies ``gap`` from the next one's; the
    ground height anywhere in a course's slot is that course's height at the local point."""
    ts = {n: make_terrain(n) for n in NAMES}
    reach = {"flat": (-12.0, 12.0, -12.0, 12.0)}
    cs = CourseSet(ts, reach=reach)
    boxes = []
    for n, t in ts.items():
        b = reach.get(n, t.bounds())
        o = cs.origin(n)
        boxes.append((b[0] + o[0], b[1] + o[0]))
    for (a0, a1), (b0, b1) in zip(boxes, boxes[1:]):
        assert b0 - a1 == pytest.approx(cs.params.gap)
    rng = np.random.default_rng(0)
    for n, t in ts.items():
        b = t.bounds()
        local = np.column_stack([rng.uniform(b[0], b[1], 400), rng.uniform(b[2], b[3], 400)])
        np.testing.assert_allclose(cs.height_at(local + cs.origin(n)), t.height_at(local), atol=1e-9)
    assert cs.spawn_points().shape == (4 * len(NAMES), 3)


def _drop(terrain, starts_xy: np.ndarray, steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Robots dropped at ``starts_xy`` (standing PD targets) for ``steps`` control steps: trunk
    positions and the moving parts' joint coordinates at the end."""
    w = World(SimConfig(num_envs=len(starts_xy), device="cpu"), terrain=terrain)
    z = terrain.height_at(starts_xy) + w.cfg.init_height
    w.set_start(np.column_stack([starts_xy, z]), np.zeros(len(starts_xy)))
    w.reset()
    for _ in range(steps):
        w.step()
    q = w.state_0.joint_q.numpy().reshape(w.num_envs, w.nq_world)
    return q[:, :3].astype(np.float64), q[:, 19:].astype(np.float64)


def test_a_robot_on_one_course_moves_as_on_that_course_alone():
    """Robots dropped onto the seesaw's low end and the stairs' foot inside a CourseSet end 1 s
    later where robots dropped on each course alone do (shifted by the origin), and the seesaw
    plank (a joint of every world) turns the same."""
    seesaw, stairs = make_terrain("seesaw"), make_terrain("stairs")
    cs = CourseSet({"seesaw": seesaw, "stairs": stairs})
    on_seesaw = seesaw.spawn_points()[:1, :2]
    on_stairs = stairs.spawn_points()[:1, :2] + [0.4, 0.0]
    pos, parts = _drop(cs, np.concatenate([on_seesaw + cs.origin("seesaw"), on_stairs + cs.origin("stairs")]))
    ref_seesaw, plank = _drop(seesaw, on_seesaw)
    ref_stairs, _ = _drop(stairs, on_stairs)
    np.testing.assert_allclose(pos[0, :2] - cs.origin("seesaw"), ref_seesaw[0, :2], atol=2e-4)
    np.testing.assert_allclose(pos[1, :2] - cs.origin("stairs"), ref_stairs[0, :2], atol=2e-4)
    np.testing.assert_allclose(pos[:, 2], [ref_seesaw[0, 2], ref_stairs[0, 2]], atol=2e-4)
    assert abs(plank[0, 0]) > 0.02  # the robot's weight moved the plank...
    np.testing.assert_allclose(parts[0, 0], plank[0, 0], atol=2e-4)  # ...as on the seesaw alone


def test_eval_together_matches_separate_worlds(tmp_path, monkeypatch):
    """``kresl eval --together`` (all terrains in one world, kernel and kernel+agent sharing a
    world, also in the push sweep) gives the episodes and trajectories of ``--separate`` (one
    world per terrain and controller)."""
    monkeypatch.chdir(ROOT)
    runner = CliRunner()
    common = ["eval", "--terrain", "stairs,seesaw", "--pushes", "--attempts", "1", "--controller", "all",
              "--episodes", "2", "--time-per-target", "2.5", "--workers", "0", "--push-stride", "5", "--jobs", "1"]
    out = {}
    for mode in ("together", "separate"):
        r = runner.invoke(app, common + [f"--{mode}", "--out", str(tmp_path / mode)])
        assert r.exit_code == 0, r.output
        out[mode] = json.loads((tmp_path / mode / "eval.json").read_text())
    a, b = out["together"], out["separate"]
    assert a["meta"]["together"] and not b["meta"]["together"]
    assert [r["terrain"] for r in a["terrains"]] == ["stairs", "seesaw"]
    for ra, rb in zip(a["terrains"], b["terrains"]):
        assert list(ra["controllers"]) == ["mpc", "kernel", "kernel+agent"] == list(rb["controllers"])
        for c in ra["controllers"]:
            ea, eb = ra["controllers"][c]["episodes"], rb["controllers"][c]["episodes"]
            assert ea["end"] == eb["end"] and ea["steps"] == eb["steps"]
            np.testing.assert_allclose(ea["reward_per_step"], eb["reward_per_step"], rtol=1e-3)
        from kresl_warp.evaluation.protocol import load_trajectories

        ta = load_trajectories(tmp_path / "together" / f"trajectories_{ra['terrain']}.npz")
        tb = load_trajectories(tmp_path / "separate" / f"trajectories_{ra['terrain']}.npz")
        for c in ta:
            moved = np.abs(tb[c][-1] - tb[c][0]).max()
            assert moved > 0.05, (c, moved)  # the robots walked...
            np.testing.assert_allclose(ta[c], tb[c], atol=1e-3)  # ...along the same paths
    for c, sa in a["push_sweep"]["controllers"].items():  # the buffers' peaks are the world's, not the episodes'
        sb = b["push_sweep"]["controllers"][c]
        assert (sa["success"], sa["fall"]) == (sb["success"], sb["fall"])


def test_eval_jobs_together_match_one_process(tmp_path, monkeypatch):
    """``--jobs`` with ``--together`` runs each shared world as its own process; the merged tables
    and every terrain's trajectories equal the same run in one process."""
    monkeypatch.chdir(ROOT)
    runner = CliRunner()
    common = ["eval", "--terrain", "stairs,flat", "--controller", "all", "--episodes", "1",
              "--time-per-target", "0.5", "--workers", "0", "--together"]
    for name, extra in (("one", ["--jobs", "1"]), ("jobs", ["--jobs", "2"])):
        r = runner.invoke(app, common + extra + ["--out", str(tmp_path / name)])
        assert r.exit_code == 0, r.output
    a, b = (json.loads((tmp_path / n / "eval.json").read_text()) for n in ("one", "jobs"))
    assert [r["terrain"] for r in b["terrains"]] == ["stairs", "flat"]
    from kresl_warp.evaluation.protocol import load_trajectories

    for ra, rb in zip(a["terrains"], b["terrains"]):
        assert list(rb["controllers"]) == ["mpc", "kernel", "kernel+agent"]
        for c in ra["controllers"]:
            assert ra["controllers"][c]["episodes"]["steps"] == rb["controllers"][c]["episodes"]["steps"]
            np.testing.assert_allclose(ra["controllers"][c]["episodes"]["reward_per_step"],
                                       rb["controllers"][c]["episodes"]["reward_per_step"], rtol=1e-5)
        ta = load_trajectories(tmp_path / "one" / f"trajectories_{ra['terrain']}.npz")
        tb = load_trajectories(tmp_path / "jobs" / f"trajectories_{ra['terrain']}.npz")
        assert sorted(ta) == sorted(tb) and all(np.allclose(ta[k], tb[k], atol=1e-5) for k in ta)
