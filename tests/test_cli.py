"""CLI contract: bad input gets one line on stderr and exit code 2; nothing is written."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from kresl_warp.cli.app import app

runner = CliRunner()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["bench", "--envs", "0"], "--envs must be > 0"),
        (["bench", "--device", "nonsense"], "unknown device"),
        (["bench", "--seconds", "-1"], "--seconds must be > 0"),
    ],
)
def test_bench_bad_input(args, needle, tmp_path):
    out = tmp_path / "b.json"
    r = runner.invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0]
    assert not out.exists()


def test_bench_runs_and_writes_json(tmp_path):
    out = tmp_path / "b.json"
    r = runner.invoke(app, ["bench", "--envs", "2", "--seconds", "0.2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data[0]["num_envs"] == 2
    assert data[0]["physics_steps_per_s"] > 0 and data[0]["control_physics_steps_per_s"] > 0
    assert data[0]["blowups"] == 0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["analyze", "velocity"], "give at least one --kernel or --mpc"),
        (["analyze", "velocity", "--mpc", "--seconds", "1"], "--seconds must be > 3"),
        (["analyze", "gaits", "--kernel", "missing.pt"], "not found"),
        (["analyze", "ext", "--kernel", "kresl_warp/pretrained/kernel_base.pt"], "needs kernel-ext"),
    ],
)
def test_analyze_bad_input(args, needle, tmp_path, monkeypatch):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "a")])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0]
    assert not (tmp_path / "a").exists()
