"""mp4 videos of episodes (kresl_warp.evaluation.video): two envs of a World standing on the seesaw
are recorded for 1 s (25 frames each at 25 fps) and written as two segments of one mp4.

Checks: the recorder keeps MuJoCo's joint coordinates of its own env (quaternion wxyz, the
seesaw hinge last); the mp4 decodes to 50 frames of the requested size that match the direct
renders, with each segment's caption bar; the robot and the targets are visible; an error while
writing leaves neither a partial video nor a temp file (and an older video untouched).

Skipped where offscreen GL (``MUJOCO_GL=egl|osmesa``) or an mp4 writer (``pip install
kresl[video]``) is unavailable.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from kresl_warp.evaluation import video as V

W, H = 320, 240
"""Test video size [px]."""
STEPS = 193
"""Control steps recorded: frames at steps 0, 8, ..., 192 (25 frames = 1 s at 25 fps)."""
TARGETS = np.array([[0.0, 0.0], [1.5, 0.3]])
"""Targets drawn in every frame, world xy [m]."""


@functools.lru_cache(maxsize=1)
def _unsupported() -> str | None:
    """Why videos cannot be made here, or None."""
    try:
        V.check_video_support()
    except RuntimeError as exc:
        return str(exc)
    return None


@pytest.fixture(scope="module")
def recorded() -> dict:
    """Two envs on the seesaw (different headings), each recorded for 1 s; the World's state at
    the last kept step."""
    reason = _unsupported()
    if reason:
        pytest.skip(f"no video support here: {reason}")
    from kresl_warp.config import SimConfig
    from kresl_warp.sim import World
    from kresl_warp.terrains.registry import make_terrain

    terrain = make_terrain("seesaw", {})
    world = World(SimConfig(num_envs=2, device="cpu"), terrain=terrain)
    start = terrain.spawn_points()[:2] + [0.0, 0.0, 0.3]
    world.set_start(start, np.array([0.0, 0.6]))
    world.reset()
    recs = [V.VideoRecorder(world, env=e, fps=25) for e in range(2)]
    state = None
    for k in range(STEPS):
        world.step()
        for r in recs:
            r.capture(k, TARGETS, label=f"env {r.env}")
        if k == STEPS - 1:
            state = world.numpy_state()
    return {"world": world, "recs": recs, "state": state}


def _decode(path) -> np.ndarray:
    """All frames of a video, RGB. Shape: (T, H, W, 3), uint8."""
    try:
        import imageio.v2 as iio

        with iio.get_reader(str(path), format="FFMPEG") as r:
            return np.stack([np.asarray(f) for f in r])  # len(r) is unknown (maxsize): no list(r)
    except ImportError:
        import cv2

        cap, frames = cv2.VideoCapture(str(path)), []
        ok, f = cap.read()
        while ok:
            frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
            ok, f = cap.read()
        cap.release()
        return np.stack(frames)


def test_recorder_keeps_each_envs_mujoco_qpos(recorded):
    state, recs = recorded["state"], recorded["recs"]
    for r in recs:
        frames = r.frames
        assert r.stride == 8 and [f.step for f in frames] == list(range(0, STEPS, 8))
        last = frames[-1]
        assert last.qpos.shape == (r.model.nq,) == (20,)  # free joint 7 + legs 12 + seesaw hinge
        e = r.env
        np.testing.assert_allclose(last.qpos[:3], state["root_pos"][e], atol=1e-6)
        np.testing.assert_allclose(last.qpos[3:7], state["root_quat"][e][[3, 0, 1, 2]], atol=1e-6)  # xyzw -> wxyz
        np.testing.assert_allclose(last.qpos[7:19], state["q"][e], atol=1e-6)
        assert last.targets.shape == (2, 3) and np.allclose(last.targets[:, :2], TARGETS)
        assert last.label == f"env {e}" and last.time == pytest.approx(STEPS * 0.005)
    assert not np.allclose(recs[0].frames[-1].qpos[:7], recs[1].frames[-1].qpos[:7], atol=1e-3)


def test_video_decodes_to_the_rendered_segments(recorded, tmp_path):
    recs = recorded["recs"]
    path = V.write_video(tmp_path / "out" / "eval.mp4", [("MPC", recs[0]), ("kernel", recs[1])], width=W, height=H)
    assert path == tmp_path / "out" / "eval.mp4" and path.stat().st_size > 0
    assert sorted(p.name for p in path.parent.iterdir()) == ["eval.mp4"]  # no temp file left
    video = _decode(path)
    assert video.shape == (50, H, W, 3)
    with V.FrameRenderer(recs[0].model, W, H) as r:
        first = r.render(recs[0].frames[0], "MPC", V.SEGMENT_RGB[0]).astype(float)
    assert np.abs(video[0] - first).mean() < 6.0  # lossy encoding only
    bar = video[:, 2:8, -40:].reshape(50, -1, 3).mean(axis=1)  # caption bar, right of the text
    assert np.all(bar[:25, 0] > bar[:25, 2] + 60) and np.all(bar[25:, 2] > bar[25:, 0] + 60)  # orange, then blue


def test_robot_and_targets_are_visible(recorded):
    rec = recorded["recs"][0]
    frame = rec.frames[-1]
    with V.FrameRenderer(rec.model, W, H) as r:
        img = r.render(frame).astype(float)
        trunk = r.data.xpos[r.trunk].copy()
        away = frame.qpos.copy()
        away[1] += 5.0  # the robot 5 m to the side, the camera still on its old spot
        gone = r.render(dataclasses.replace(frame, qpos=away), lookat=trunk).astype(float)
        bare = r.render(dataclasses.replace(frame, targets=np.zeros((0, 3)))).astype(float)
    centre = (slice(H // 2 - 20, H // 2 + 20), slice(W // 2 - 20, W // 2 + 20))
    assert np.abs(img[centre] - gone[centre]).mean() > 20.0
    changed = np.abs(img - bare).max(axis=2) > 30
    assert changed.sum() > 100  # the target posts


def test_error_leaves_no_partial_file(recorded, tmp_path, monkeypatch):
    recs = recorded["recs"]
    path = tmp_path / "eval.mp4"
    path.write_bytes(b"older video")
    render = V.FrameRenderer.render
    calls = {"n": 0}

    def failing(self, *args, **kw):
        calls["n"] += 1
        if calls["n"] > 30:  # in the second segment
            raise RuntimeError("render failed")
        return render(self, *args, **kw)

    monkeypatch.setattr(V.FrameRenderer, "render", failing)
    with pytest.raises(RuntimeError, match="render failed"):
        V.write_video(path, [("MPC", recs[0]), ("kernel", recs[1])], width=W, height=H)
    assert calls["n"] == 31
    assert path.read_bytes() == b"older video"
    assert [p.name for p in tmp_path.iterdir()] == ["eval.mp4"]


def test_bad_requests_write_nothing(recorded, tmp_path):
    recs = recorded["recs"]
    empty = V.VideoRecorder(recorded["world"], env=1)
    with pytest.raises(ValueError, match="no frames"):
        V.write_video(tmp_path / "a.mp4", [("MPC", recs[0]), ("kernel", empty)], width=W, height=H)
    with pytest.raises(ValueError, match=".mp4"):
        V.write_video(tmp_path / "a.avi", [("MPC", recs[0])], width=W, height=H)
    with pytest.raises(ValueError, match="even"):
        V.write_video(tmp_path / "a.mp4", [("MPC", recs[0])], width=W + 1, height=H)
    with pytest.raises(ValueError, match="env"):
        V.VideoRecorder(recorded["world"], env=2)
    assert list(tmp_path.iterdir()) == []


def test_opencv_writer(recorded, tmp_path):
    pytest.importorskip("cv2", reason="OpenCV (the fallback writer) is not installed")
    world = recorded["world"]
    short = V.VideoRecorder(world, env=0)
    for k in range(33):  # frames at steps 0, 8, ..., 32
        world.step()
        short.capture(k, TARGETS[0])
    path = V.write_video(tmp_path / "cv.mp4", [("MPC", short)], width=W, height=H, writer="opencv")
    assert _decode(path).shape == (5, H, W, 3)
