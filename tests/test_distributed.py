"""The distributed training path on the CPU (issue #23, #26): two torchrun ranks on gloo.

``kresl train --device cpu --procs 2`` re-runs itself under torchrun; each rank steps its own envs
(seed + rank) and rsl-rl-lib averages the gradients, so after every PPO update both ranks hold the
same weights although their rollouts differ.

Runs: ``python -m pytest tests/test_distributed.py -q`` (two processes, about a minute on 2 cores)
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import kresl_warp

ROOT = Path(kresl_warp.__file__).resolve().parent.parent
KERNEL = ROOT / "kresl_warp" / "pretrained" / "kernel_base.pt"


def _train(args: list[str], timeout: float = 300.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "kresl_warp.cli.app", "train", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _state(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def test_two_cpu_ranks_hold_the_same_weights_after_updates(tmp_path):
    out = tmp_path / "run"
    # 2 envs per rank x 24 steps = 96 env steps per iteration over both ranks: 2 iterations
    r = _train(["--kernel", str(KERNEL), "--device", "cpu", "--procs", "2", "--envs", "4", "--steps", "192",
                "--terrain", "flat", "--seed", "3", "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    assert "each of 2 ranks" in r.stderr
    assert r.stderr.count("it 2/2") == 1, "rank 1 should stay quiet"
    a, b = _state(out / "checkpoint.pt"), _state(out / ".rank1" / "checkpoint.pt")
    assert a["iteration"] == b["iteration"] == 2
    assert a["env_steps"] == b["env_steps"] == 192  # both ranks' steps
    for key in ("actor_state_dict", "critic_state_dict"):
        sa, sb = a["alg"][key], b["alg"][key]
        assert sa.keys() == sb.keys()
        for name in sa:
            assert torch.equal(sa[name], sb[name]), f"{key}.{name} differs between the ranks"
    # the weights moved (an update happened: the std starts at the preset's 0.2 everywhere) ...
    std = [v for k, v in a["alg"]["actor_state_dict"].items() if k.endswith("std_param")]
    assert std and not torch.allclose(std[0], torch.full_like(std[0], 0.2))
    # ... and the ranks saw different rollouts (seed + rank), so equal weights mean averaged gradients
    rows = [list(csv.DictReader(open(p / "metrics.csv"))) for p in (out, out / ".rank1")]
    assert [r["reward_per_step"] for r in rows[0]] != [r["reward_per_step"] for r in rows[1]]
    assert (out / "policy.onnx").is_file() and not (out / ".rank1" / "policy.onnx").exists()
    cfg = (out / "train.json").read_text()
    assert '"ranks": 2' in cfg and '"nconmax": 32' in cfg


@pytest.mark.parametrize("args, needle", [
    (["--procs", "0"], "--procs must be >= 1"),
    (["--procs", "2", "--envs", "5"], "does not split"),
    (["--procs", "2", "--gpus", "2"], "pass one of them"),
    (["--procs", "2", "--device", "cuda:0"], "--procs trains on the CPU"),
    (["--buffers", "big"], "--buffers must be one of"),
    (["--engine", "bullet"], "--engine must be one of"),
])
def test_bad_distributed_options(args, needle, tmp_path):
    from typer.testing import CliRunner

    from kresl_warp.cli.app import app

    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", "--kernel", str(KERNEL), "--out", str(out), *args])
    assert r.exit_code != 0
    assert needle in r.output
    assert not out.exists()


def test_bad_input_under_procs_is_one_line(tmp_path):
    """A kernel that is not there, with ``--procs 2``: the launching process refuses it in one line
    before any rank starts; and where ranks do refuse their input (run under the torchrun wrapper
    directly), their lines are all that is printed (no torchrun traceback or report), exit code 2."""
    from typer.testing import CliRunner

    from kresl_warp.cli.app import app

    out, missing = tmp_path / "run", tmp_path / "missing.pt"
    r = CliRunner().invoke(app, ["train", "--kernel", str(missing), "--procs", "2", "--device", "cpu",
                                 "--out", str(out)])
    assert r.exit_code == 2 and "not found" in r.output and "Traceback" not in r.output
    assert not out.exists()

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "kresl_warp.distributed", "--standalone", "--nproc_per_node=2",
                        "-m", "kresl_warp.cli.app", "train", "--kernel", str(missing), "--device", "cpu",
                        "--out", str(out)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    lines = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.strip() and not ln.startswith("Warp CUDA")]
    assert p.returncode == 2, p.stderr
    assert lines == [f"error: kernel file {missing} not found"] * 2, lines


def test_ctrl_c_stops_both_ranks_with_a_checkpoint_and_no_traceback(tmp_path):
    """Ctrl-C (SIGINT to the whole process group, as a terminal or GNU timeout sends it) during a
    ``--procs 2`` run: the ranks stop together after their iteration and save, torchrun stays out
    of it (no traceback, no second signal to the saving ranks), and the command exits 130 with the
    one ``interrupted:`` line."""
    import signal
    import time

    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.Popen([sys.executable, "-m", "kresl_warp.cli.app", "train", "--kernel", str(KERNEL), "--device",
                          "cpu", "--procs", "2", "--envs", "4", "--steps", "100000", "--terrain", "flat", "--seed", "3",
                          "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        deadline = time.time() + 240
        # two iterations logged by rank 0: both ranks are in the training loop
        while time.time() < deadline and p.poll() is None:
            rows = (out / "metrics.csv").read_text().splitlines() if (out / "metrics.csv").exists() else []
            if len(rows) >= 3:
                break
            time.sleep(0.5)
        assert p.poll() is None, p.communicate()[1][-3000:]
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err[-3000:]
    assert "interrupted: checkpoint saved at iteration" in err
    assert "Traceback" not in err and "SignalException" not in err, err[-3000:]
    a, b = _state(out / "checkpoint.pt"), _state(out / ".rank1" / "checkpoint.pt")
    assert a["iteration"] == b["iteration"] >= 2
