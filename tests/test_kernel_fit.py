"""Kernel MLP, dataset and `kresl fit-kernel` on a small synthetic dataset (CPU, torch).

The synthetic labels are a smooth known function of the kernel inputs, walked like the trot
data collection (t_stance 0.2 s, r_swing 0.4), so a fit must bring the validation L1 down.
"""

from __future__ import annotations

import json
import pickle
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from kresl_warp.cli.app import app
from kresl_warp.errors import BadInput
from kresl_warp.config import load_config
from kresl_warp.kernel import dataset as kds
from kresl_warp.kernel import fit as kfit
from kresl_warp.kernel.model import (
    IN_DIM,
    VARIANTS,
    KernelMLP,
    kernel_features,
    load_kernel,
    save_kernel,
)

runner = CliRunner()

THETA = np.array([0.9, 0.4, 0.4, 0.9])
R_SWING = 0.4
T_STEP = 0.2 / (1 - R_SWING)
HIP = np.array([[0.18, -0.13], [0.18, 0.13], [-0.18, -0.13], [-0.18, 0.13]])


def norm_phase(phi: np.ndarray) -> np.ndarray:
    """SPEC's normalised phase: swing [1, 2], stance (0, 1)."""
    return np.where(phi <= R_SWING, 1.0 + phi / R_SWING, (phi - R_SWING) / (1.0 - R_SWING))


def synthetic_feet(v, yaw, pn, sh, rh) -> np.ndarray:
    """A smooth function of the kernel inputs, continuous across the swing/stance wrap. (M, 12)."""
    feet = np.zeros((v.shape[0], 4, 3))
    swing = pn >= 1.0
    for leg in range(4):
        c = np.cos(np.pi * pn[:, leg])
        feet[:, leg, 0] = HIP[leg, 0] + 0.08 * v[:, 0] * c - 0.03 * yaw * np.sign(HIP[leg, 1]) * c
        feet[:, leg, 1] = HIP[leg, 1] + 0.08 * v[:, 1] * c + 0.03 * yaw * np.sign(HIP[leg, 0]) * c
        lift = np.where(swing[:, leg], np.sin(np.pi * (pn[:, leg] - 1.0)), 0.0)
        feet[:, leg, 2] = -rh + sh * lift
    return feet.reshape(-1, 12)


def make_arrays(num_segments: int = 16, seg_len: int = 100, seed: int = 0, vary_heights: bool = False) -> dict:
    """Two envs walking alternate segments; every segment holds its commands constant."""
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in kds.COLUMNS}
    env_time = [0.0, 0.0]
    for s in range(num_segments):
        env = s % 2
        v = np.tile(rng.uniform([-0.5, -0.2], [0.5, 0.2]), (seg_len, 1))
        yaw = np.full(seg_len, rng.uniform(-0.7, 0.7))
        sh = np.full(seg_len, rng.uniform(0.05, 0.18) if vary_heights else 0.10)
        rh = np.full(seg_len, rng.uniform(0.18, 0.28) if vary_heights else 0.24)
        t = env_time[env] + 0.005 * np.arange(seg_len)
        env_time[env] = t[-1] + 0.005
        phase = (THETA + t[:, None] / T_STEP) % 1.0
        pn = norm_phase(phase)
        cols["v_cmd"].append(v)
        cols["yaw_cmd"].append(yaw)
        cols["q"].append(rng.normal(0, 0.1, (seg_len, 12)) + np.tile([0.0, 0.9, -1.8], 4))
        cols["phase"].append(phase)
        cols["phase_norm"].append(pn)
        cols["step_height"].append(sh)
        cols["ride_height"].append(rh)
        cols["feet"].append(synthetic_feet(v, yaw, pn, sh, rh))
        cols["env"].append(np.full(seg_len, env))
        cols["segment"].append(np.full(seg_len, s))
        cols["time"].append(t)
        cols["swing"].append((phase <= R_SWING).astype(np.int8))
    return {k: np.concatenate(v) for k, v in cols.items()}


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "ds"
    kds.save_dataset(path, make_arrays(), {"config": {"gait": "trot", "t_stance": 0.2}})
    return path


@pytest.fixture(scope="module")
def ext_dataset_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "ds_ext"
    kds.save_dataset(path, make_arrays(num_segments=40, seg_len=25, seed=1, vary_heights=True), {"config": {}})
    return path


# --- dataset --------------------------------------------------------------------------------


def test_dataset_round_trip(dataset_dir):
    ds = kds.load_dataset(dataset_dir)
    assert ds.num_samples == 1600 and ds.num_segments == 16
    assert ds.meta["counts"] == {"samples": 1600, "segments": 16, "envs": 2}
    assert ds["feet"].dtype == np.float32 and ds["segment"].dtype == np.int32 and ds["swing"].dtype == np.int8
    assert kds.load_dataset(dataset_dir / kds.DATASET_NPZ).num_samples == 1600  # the .npz path works too


@pytest.mark.parametrize("seed", [0, 1, 7])
@pytest.mark.parametrize("frac", [0.1, 0.2, 0.5])
def test_split_never_shares_a_segment(dataset_dir, seed, frac):
    seg = kds.load_dataset(dataset_dir)["segment"]
    tr, va = kds.split_by_segments(seg, frac, seed)
    assert not set(seg[tr]) & set(seg[va])
    assert len(tr) + len(va) == len(seg) and len(np.union1d(tr, va)) == len(seg)
    assert len(set(seg[va])) == max(1, round(frac * 16))
    tr2, va2 = kds.split_by_segments(seg, frac, seed)
    assert np.array_equal(va, va2)  # seeded
    sub = kds.subsample_targets(seg, tr, 3, seed)
    kept = set(seg[sub])
    assert len(kept) == 3 and kept <= set(seg[tr])
    assert all((seg[sub] == s).sum() == (seg == s).sum() for s in kept)  # whole segments


def test_split_refuses_one_segment():
    with pytest.raises(BadInput, match="at least 2 segments"):
        kds.split_by_segments(np.zeros(10, np.int32))


def _write_npz(folder, arrays, meta="{}"):
    folder.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(folder / kds.DATASET_NPZ, **arrays)
    (folder / kds.DATASET_JSON).write_text(meta)
    return folder


def test_dataset_missing_column_is_refused(tmp_path):
    arrays = make_arrays(4, 10)
    del arrays["feet"]
    folder = _write_npz(tmp_path / "d", arrays)
    with pytest.raises(BadInput, match="missing column.*feet") as err:
        kds.load_dataset(folder)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda a: a.update(feet=a["feet"][:, :11]), "'feet' has shape"),
        (lambda a: a.update(v_cmd=a["v_cmd"][:-1]), "'v_cmd' has shape"),
        (lambda a: a.update(phase=a["phase"] + 1.0), "'phase' must lie in"),
        (lambda a: a["yaw_cmd"].__setitem__(3, np.nan), "non-finite"),
    ],
)
def test_dataset_bad_shapes_are_refused(tmp_path, mutate, needle):
    arrays = make_arrays(4, 10)
    mutate(arrays)
    with pytest.raises(BadInput, match=needle):
        kds.load_dataset(_write_npz(tmp_path / "d", arrays))


def test_dataset_missing_or_corrupt_files(tmp_path):
    with pytest.raises(BadInput, match="not found"):
        kds.load_dataset(tmp_path / "nope")
    folder = _write_npz(tmp_path / "d", make_arrays(4, 10))
    (folder / kds.DATASET_JSON).write_text("{not json")
    with pytest.raises(BadInput, match="not valid JSON"):
        kds.load_dataset(folder)
    (folder / kds.DATASET_JSON).unlink()
    with pytest.raises(BadInput, match="no dataset.json"):
        kds.load_dataset(folder)
    folder = _write_npz(tmp_path / "e", make_arrays(4, 10))
    (folder / kds.DATASET_NPZ).write_bytes(b"PK\x03\x04 garbage garbage")
    with pytest.raises(BadInput, match="cannot read"):
        kds.load_dataset(folder)


# --- model and checkpoint -------------------------------------------------------------------


def _random_inputs(b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.rand(b, 2, generator=g) - 0.5,
        torch.rand(b, generator=g) - 0.5,
        2 * torch.rand(b, 4, generator=g),
        0.05 + 0.13 * torch.rand(b, generator=g),
        0.18 + 0.1 * torch.rand(b, generator=g),
    )


def _model_with_stats(variant: str) -> KernelMLP:
    torch.manual_seed(0)
    m = KernelMLP(variant)
    x = kernel_features(variant, *_random_inputs(64))
    m.set_normalization(x, torch.randn(x.shape[0], m.out_dim) * 0.1)
    return m.eval()


@pytest.mark.parametrize("variant", VARIANTS)
def test_uniform_forward_and_features(variant):
    m = _model_with_stats(variant)
    inp = _random_inputs(5)
    assert m(*inp).shape == (5, 12)
    rows = m.features(*inp)
    assert rows.shape == ((20 if variant == "ind" else 5), IN_DIM[variant])
    if variant != "ext":  # base / ind ignore the height commands
        assert torch.equal(m(*inp[:3]), m(*inp))


def test_ind_reassembles_one_row_per_leg():
    m = _model_with_stats("ind")
    v, yaw, pn, *_ = _random_inputs(3)
    feet = m(v, yaw, pn)
    for leg in range(4):
        row = torch.cat([v, yaw[:, None], pn[:, leg : leg + 1], torch.eye(4)[leg].expand(3, 4)], dim=1)
        assert torch.allclose(feet[:, 3 * leg : 3 * leg + 3], m.predict_rows(row), atol=1e-6)


@pytest.mark.parametrize("variant", VARIANTS)
def test_checkpoint_round_trip_is_identical(tmp_path, variant):
    m = _model_with_stats(variant)
    save_kernel(m, tmp_path / "k.pt", {"note": "hello", "scores": [1.0, 2.0]})
    m2 = load_kernel(tmp_path / "k.pt")
    assert m2.variant == variant and not m2.training
    assert m2.meta == {"note": "hello", "scores": [1.0, 2.0]}
    inp = _random_inputs(33, seed=3)
    assert torch.equal(m(*inp), m2(*inp))
    assert not list(tmp_path.glob(".*.tmp"))  # the temp file was renamed away


def _foreign(path, obj):
    torch.save(obj, path)
    return path


class _Evil:
    pass


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda p: p.write_bytes(b"\x00not a checkpoint at all"), "not a readable"),
        (lambda p: _foreign(p, torch.zeros(3)), "foreign file"),
        (lambda p: _foreign(p, {"weights": torch.zeros(3)}), "foreign file"),
        (lambda p: _foreign(p, {"format": "kresl-kernel", "version": 1}), "missing or malformed 'arch'"),
        (lambda p: p.write_bytes(pickle.dumps(_Evil(), protocol=2)), "not a readable"),
    ],
)
def test_corrupt_and_foreign_checkpoints_are_refused(tmp_path, make, needle):
    path = tmp_path / "bad.pt"
    make(path)
    with pytest.raises(BadInput, match=needle) as err:
        load_kernel(path)
    assert "\n" not in str(err.value)


def test_checkpoint_with_wrong_keys_shapes_or_variant_is_refused(tmp_path):
    m = _model_with_stats("base")
    save_kernel(m, tmp_path / "k.pt")
    good = torch.load(tmp_path / "k.pt", weights_only=True)

    def variant(d, new):
        d["arch"]["variant"] = new

    cases = [
        (lambda d: d["state_dict"].pop("net.0.weight"), "missing"),
        (lambda d: d["state_dict"].__setitem__("extra", torch.zeros(1)), "unexpected"),
        (lambda d: d["state_dict"].__setitem__("net.0.weight", torch.zeros(256, 8)), "shape"),
        (lambda d: variant(d, "ind"), "shape"),  # ind rows are 8 wide
        (lambda d: variant(d, "huge"), "unknown variant"),
        (lambda d: d.__setitem__("version", 99), "unsupported version"),
    ]
    for i, (mutate, needle) in enumerate(cases):
        d = torch.load(tmp_path / "k.pt", weights_only=True)
        mutate(d)
        torch.save(d, tmp_path / f"bad{i}.pt")
        with pytest.raises(BadInput, match=needle):
            load_kernel(tmp_path / f"bad{i}.pt")
    assert set(good) == {"format", "version", "arch", "state_dict", "meta"}
    with pytest.raises(BadInput, match="not found"):
        load_kernel(tmp_path / "missing.pt")


# --- training -------------------------------------------------------------------------------


def test_fit_loss_falls_and_writes_outputs(dataset_dir, tmp_path):
    ds = kds.load_dataset(dataset_dir)
    cfg = kfit.FitConfig(epochs=12, data=str(dataset_dir))
    r = kfit.fit(cfg, ds, tmp_path / "run")
    m = r.metrics
    assert m["complete"] and len(m["val_l1"]) == 12
    assert r.best_val_l1 < 0.25 * m["val_l1_initial"], (r.best_val_l1, m["val_l1_initial"])
    assert r.train_l1[-1] < 0.5 * r.train_l1[0]
    assert r.best_val_l1 == min(r.val_l1) and r.val_l1[r.best_epoch - 1] == r.best_val_l1
    assert m["lr"][-1] == pytest.approx(0.7 * 0.0024)  # linear decay to 0.7x at the last step
    run = tmp_path / "run"
    on_disk = json.loads((run / "metrics.json").read_text())
    assert on_disk["best_val_l1"] == r.best_val_l1 and on_disk["units"] == "m"
    assert load_config(kfit.FitConfig, run / "fit_config.json") == cfg
    assert (run / "loss_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert list((run / "tb").glob("events.out.tfevents.*"))
    k = load_kernel(run / "kernel.pt")
    assert k.meta["best_val_l1"] == r.best_val_l1
    inp = _random_inputs(10)
    assert torch.equal(k(*inp), r.model(*inp))  # the checkpoint is the best epoch's model
    # the reported val L1 is in metres: recompute it from the checkpoint on the val split
    _, va = kds.split_by_segments(ds["segment"], cfg.val_fraction, cfg.split_seed)
    c = kds.torch_columns(ds, va)
    with torch.no_grad():
        pred = k(c["v_cmd"], c["yaw_cmd"], c["phase_norm"])
    assert float((pred - c["feet"]).abs().mean()) == pytest.approx(r.best_val_l1, rel=1e-4)
    # ... and its breakdown by axis for stance and swing feet
    err = (pred - c["feet"]).abs().reshape(-1, 4, 3)
    swing = c["phase_norm"] >= 1.0
    for name, mask in (("stance", ~swing), ("swing", swing)):
        part = m["val_l1_by_part"][name]
        assert part["feet"] == int(mask.sum())
        for a, axis in enumerate("xyz"):
            assert part[axis] == pytest.approx(float(err[..., a][mask].mean()), rel=1e-4)


def test_kept_epochs_hold_that_epochs_weights(dataset_dir, tmp_path):
    ds = kds.load_dataset(dataset_dir)
    cfg = kfit.FitConfig(epochs=4, keep_every=2, hidden=32, data=str(dataset_dir))
    r = kfit.fit(cfg, ds, tmp_path / "run")
    kept = sorted((tmp_path / "run" / "epochs").glob("*.pt"))
    assert [p.name for p in kept] == ["epoch_002.pt", "epoch_004.pt"]
    _, va = kds.split_by_segments(ds["segment"], cfg.val_fraction, cfg.split_seed)
    c = kds.torch_columns(ds, va)
    for path in kept:
        k = load_kernel(path)
        epoch = k.meta["epoch"]
        with torch.no_grad():
            l1 = float((k(c["v_cmd"], c["yaw_cmd"], c["phase_norm"]) - c["feet"]).abs().mean())
        assert l1 == pytest.approx(r.val_l1[epoch - 1], rel=1e-4)  # that epoch's validation L1, recomputed
    if r.best_epoch == 4:
        inp = _random_inputs(10)
        assert torch.equal(load_kernel(kept[-1])(*inp), r.model(*inp))


def test_init_trains_on_from_a_checkpoint(dataset_dir, tmp_path):
    ds = kds.load_dataset(dataset_dir)
    first = kfit.fit(kfit.FitConfig(epochs=2, hidden=32, data=str(dataset_dir)), ds, tmp_path / "a")
    start = load_kernel(tmp_path / "a" / "kernel.pt")
    r = kfit.fit(kfit.FitConfig(epochs=1, hidden=32, lr=1e-12, init=str(tmp_path / "a" / "kernel.pt")), ds, None)
    # before its first step the second fit scores the checkpoint's best val L1, with its normalisation
    assert r.metrics["val_l1_initial"] == pytest.approx(first.best_val_l1, rel=1e-5)
    for name in ("in_mean", "in_std", "out_mean", "out_std"):
        assert torch.equal(getattr(r.model, name), getattr(start, name))
    with pytest.raises(BadInput, match="kernel-base 4x32; this fit is kernel-ext"):
        kfit.fit(kfit.FitConfig(variant="ext", epochs=1, hidden=32, init=str(tmp_path / "a" / "kernel.pt")), ds, None)


def test_diverged_fit_is_refused(dataset_dir, tmp_path):
    ds = kds.load_dataset(dataset_dir)
    with pytest.raises(kfit.Diverged, match="never finite"):
        kfit.fit(kfit.FitConfig(epochs=1, lr=1e30, hidden=16), ds, tmp_path / "d")
    assert not (tmp_path / "d" / "kernel.pt").exists()


@pytest.mark.parametrize("variant", ["ind", "ext"])
def test_other_variants_fit(ext_dataset_dir, variant):
    ds = kds.load_dataset(ext_dataset_dir)
    r = kfit.fit(kfit.FitConfig(variant=variant, epochs=20), ds, None)
    assert r.best_val_l1 < 0.5 * r.metrics["val_l1_initial"]
    assert r.metrics["train_rows"] == (4 if variant == "ind" else 1) * r.metrics["train_samples"]
    parts = r.metrics["val_l1_by_part"]
    assert parts["stance"]["feet"] + parts["swing"]["feet"] == 4 * r.metrics["val_samples"]


def test_fit_seeds_summary(dataset_dir, tmp_path):
    ds = kds.load_dataset(dataset_dir)
    s = kfit.fit_seeds(kfit.FitConfig(epochs=2, hidden=32), ds, tmp_path / "s", seeds=2)
    assert s["seeds"] == [0, 1] and len(s["best_val_l1"]) == 2 and s["std"] > 0
    assert s["mean"] == pytest.approx(np.mean(s["best_val_l1"]))
    assert (tmp_path / "s" / "seed_0" / "kernel.pt").exists() and (tmp_path / "s" / "seed_1" / "kernel.pt").exists()
    best = load_kernel(tmp_path / "s" / "kernel.pt")
    assert best.meta["best_val_l1"] == min(s["best_val_l1"])
    assert json.loads((tmp_path / "s" / "summary.json").read_text())["best_seed"] == s["best_seed"]


def test_targets_study_table(tmp_path):
    folder = kds.save_dataset(tmp_path / "d", make_arrays(num_segments=32, seg_len=20))
    ds = kds.load_dataset(folder)
    cfg = kfit.FitConfig(epochs=1, hidden=32)
    assert kfit.targets_study_sizes(ds, cfg) == [10, 25]  # 26 training targets
    table = kfit.run_targets_study(cfg, ds, tmp_path / "study")
    assert [row["targets"] for row in table] == [10, 25]
    assert table[0]["train_samples"] == 10 * 20 and table[1]["paper_val_l1"] == 9.1e-4
    assert (tmp_path / "study" / "study_targets.md").read_text().count("\n| ") == 3
    assert json.loads((tmp_path / "study" / "study_targets.json").read_text())["rows"] == table


def test_tune_without_optuna_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)
    with pytest.raises(BadInput, match="pip install optuna"):
        kfit.require_optuna()


def test_tune_runs(dataset_dir, tmp_path):
    pytest.importorskip("optuna")
    ds = kds.load_dataset(dataset_dir)
    best, report = kfit.tune(kfit.FitConfig(epochs=1), ds, tmp_path, trials=2)
    assert len(report["trials"]) == 2 and report["best_value"] > 0
    assert best.lr == report["best_params"]["lr"] and (tmp_path / "tune.json").exists()


# --- CLI ------------------------------------------------------------------------------------


def _one_line(r) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    return lines[0]


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--variant", "huge"], "unknown kernel variant"),
        (["--epochs", "0"], "--epochs must be > 0"),
        (["--epochs", "-3"], "--epochs must be > 0"),
        (["--seeds", "0"], "--seeds must be > 0"),
        (["--keep-every", "-1"], "--keep-every must be >= 0"),
        (["--lr", "0"], "--lr must be > 0"),
        (["--init", "no/such.pt"], "is not a file"),
        (["--study", "lr"], "unknown --study"),
        (["--device", "tpu"], "unknown device"),
        (["--device", "cuda:7"], "not available"),
    ],
)
def test_cli_bad_options(dataset_dir, tmp_path, extra, needle):
    out = tmp_path / "out"
    r = runner.invoke(app, ["fit-kernel", "--data", str(dataset_dir), "--out", str(out), *extra])
    assert r.exit_code == 2 and needle in _one_line(r)
    assert not out.exists()


def test_cli_corrupt_init_is_refused(dataset_dir, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    out = tmp_path / "out"
    r = runner.invoke(app, ["fit-kernel", "--data", str(dataset_dir), "--out", str(out), "--init", str(bad)])
    assert r.exit_code == 2 and "not a readable kernel checkpoint" in _one_line(r)
    assert not (out / "kernel.pt").exists()


def test_cli_bad_data(tmp_path):
    out = tmp_path / "out"
    r = runner.invoke(app, ["fit-kernel", "--data", str(tmp_path / "nope"), "--out", str(out)])
    assert r.exit_code == 2 and "not found" in _one_line(r)
    folder = _write_npz(tmp_path / "corrupt", make_arrays(4, 10))
    (folder / kds.DATASET_NPZ).write_bytes(b"garbage")
    r = runner.invoke(app, ["fit-kernel", "--data", str(folder), "--out", str(out)])
    assert r.exit_code == 2 and "cannot read" in _one_line(r)
    arrays = make_arrays(4, 10)
    del arrays["phase_norm"]
    r = runner.invoke(app, ["fit-kernel", "--data", str(_write_npz(tmp_path / "m", arrays)), "--out", str(out)])
    assert r.exit_code == 2 and "missing column(s) phase_norm" in _one_line(r)
    assert not out.exists()


def test_cli_existing_out_needs_force(dataset_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    r = runner.invoke(app, ["fit-kernel", "--data", str(dataset_dir), "--out", str(out), "--epochs", "1"])
    assert r.exit_code == 2 and "--force" in _one_line(r)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    r = runner.invoke(
        app, ["fit-kernel", "--data", str(dataset_dir), "--out", str(out), "--epochs", "1", "--force"]
    )
    assert r.exit_code == 0, r.output
    assert (out / "kernel.pt").exists() and (out / "keep.txt").read_text() == "mine"


def test_cli_fits_and_reports(dataset_dir, tmp_path):
    out = tmp_path / "out"
    r = runner.invoke(
        app, ["fit-kernel", "--variant", "ind", "--data", str(dataset_dir), "--out", str(out), "--epochs", "2"]
    )
    assert r.exit_code == 0, r.output
    assert "kernel-ind: best val L1" in r.output and "val L1 by foot axis [mm]: stance x" in r.output
    assert load_kernel(out / "kernel.pt").variant == "ind"
    s = json.loads((out / "summary.json").read_text())
    assert s["variant"] == "ind" and s["mean"] > 0


def test_cli_study_needs_enough_targets(tmp_path):
    folder = kds.save_dataset(tmp_path / "d", make_arrays(num_segments=8, seg_len=10))
    out = tmp_path / "out"
    r = runner.invoke(app, ["fit-kernel", "--data", str(folder), "--out", str(out), "--study", "targets"])
    assert r.exit_code == 2 and "needs >= 10 training targets" in _one_line(r)
    assert not out.exists()


def test_cli_tune(dataset_dir, tmp_path, monkeypatch):
    args = ["fit-kernel", "--data", str(dataset_dir), "--epochs", "1", "--tune", "2"]
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "optuna", None)
        r = runner.invoke(app, [*args, "--out", str(tmp_path / "no")])
        assert r.exit_code == 2 and "pip install optuna" in _one_line(r)
    assert not (tmp_path / "no").exists()
    pytest.importorskip("optuna")
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "yes")])
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "yes" / "tune.json").read_text())
    cfg = load_config(kfit.FitConfig, tmp_path / "yes" / "fit_config.json")
    assert len(report["trials"]) == 2 and cfg.lr == report["best_params"]["lr"]
    assert load_kernel(tmp_path / "yes" / "kernel.pt").hidden == report["best_params"]["hidden"]


def test_cli_study(tmp_path):
    folder = kds.save_dataset(tmp_path / "d", make_arrays(num_segments=14, seg_len=10))
    out = tmp_path / "out"
    args = ["fit-kernel", "--data", str(folder), "--out", str(out), "--study", "targets", "--epochs", "1"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "10 targets: val L1" in r.output and (out / "targets_10" / "kernel.pt").exists()
    assert (out / "study_targets.md").exists()
