"""The kernel dataset: what ``kresl collect`` writes and ``kresl fit-kernel`` reads.

A dataset is a folder holding ``dataset.npz`` (``np.savez_compressed``) and ``dataset.json``
(meta: the collection config and counts). M samples logged at 200 Hz:

==============  =========  ===========================================================
column          shape      meaning
==============  =========  ===========================================================
v_cmd           (M, 2)     planar velocity command (vx, vy) [m/s]
yaw_cmd         (M,)       yaw-rate command [rad/s]
q               (M, 12)    joint angles [rad]
phase           (M, 4)     raw gait phases of FR, FL, RR, RL in [0, 1)
phase_norm      (M, 4)     normalised phases (stance (0, 1), swing [1, 2])
step_height     (M,)       step-height command [m]
ride_height     (M,)       ride-height command [m]
feet            (M, 12)    label: foot targets in the trunk frame, (x, y, z) per leg [m]
env             (M,)       env index (int32)
segment         (M,)       global id of one walk toward one target (int32)
time            (M,)       time within the env's episode [s]
swing           (M, 4)     1 where the leg is in swing (int8)
==============  =========  ===========================================================

A "target" is a segment: validation holds out whole segments, and the data-size study keeps
a number of whole training segments.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kresl_warp.checks import describe_file
from kresl_warp.errors import BadInput
from kresl_warp.config import atomic_write_text, atomic_write_via

DATASET_NPZ = "dataset.npz"
DATASET_JSON = "dataset.json"

COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "v_cmd": ((2,), np.float32),
    "yaw_cmd": ((), np.float32),
    "q": ((12,), np.float32),
    "phase": ((4,), np.float32),
    "phase_norm": ((4,), np.float32),
    "step_height": ((), np.float32),
    "ride_height": ((), np.float32),
    "feet": ((12,), np.float32),
    "env": ((), np.int32),
    "segment": ((), np.int32),
    "time": ((), np.float32),
    "swing": ((4,), np.int8),
}
"""Required columns: per-sample shape and the dtype they are stored and loaded as."""

INPUT_COLUMNS = ("v_cmd", "yaw_cmd", "phase_norm", "step_height", "ride_height")
"""The columns any kernel variant reads (see ``model.kernel_features``)."""
LABEL_COLUMN = "feet"


def _shape_str(shape: tuple[int, ...]) -> str:
    return "(M,)" if not shape else "(" + ", ".join(["M", *map(str, shape)]) + ")"


def validate_arrays(arrays: dict[str, np.ndarray], source: str = "dataset") -> dict[str, np.ndarray]:
    """Check columns, shapes, dtypes and value ranges; return the columns in canonical dtypes.

    Raises :class:`BadInput` with a one-line message naming ``source`` and the first problem."""
    missing = [name for name in COLUMNS if name not in arrays]
    if missing:
        raise BadInput(f"{source}: missing column(s) {', '.join(missing)}")
    out: dict[str, np.ndarray] = {}
    seg = np.asarray(arrays["segment"])
    m = seg.shape[0] if seg.ndim == 1 else -1  # M is the number of rows of 'segment'
    for name, (tail, dtype) in COLUMNS.items():
        a = np.asarray(arrays[name])
        if a.dtype.kind not in "biuf":
            raise BadInput(f"{source}: column {name!r} has non-numeric dtype {a.dtype}")
        if a.ndim != 1 + len(tail) or a.shape[0] != m or tuple(a.shape[1:]) != tail:
            expected = _shape_str(tail) + (f" with M={m} (rows of 'segment')" if m >= 0 else "")
            raise BadInput(f"{source}: column {name!r} has shape {tuple(a.shape)}, expected {expected}")
        if np.dtype(dtype).kind == "f" and not np.isfinite(a).all():
            raise BadInput(f"{source}: column {name!r} holds non-finite values")
        if np.dtype(dtype).kind == "i" and a.dtype.kind == "f" and not np.array_equal(a, np.round(a)):
            raise BadInput(f"{source}: column {name!r} must hold integers")
        out[name] = a.astype(dtype, copy=False)
    if not m or m <= 0:
        raise BadInput(f"{source}: holds no samples")
    if (out["phase"] < 0).any() or (out["phase"] > 1).any():  # 1.0 allowed: float32 rounding of 1 - eps
        raise BadInput(f"{source}: column 'phase' must lie in [0, 1)")
    if (out["phase_norm"] < 0).any() or (out["phase_norm"] > 2).any():
        raise BadInput(f"{source}: column 'phase_norm' must lie in [0, 2]")
    return out


@dataclass
class KernelDataset:
    """A validated dataset held in memory.

    Attributes:
        arrays: the columns of :data:`COLUMNS`. Shapes: (M, ...).
        meta: the ``dataset.json`` content (collection config, counts).
        path: the folder it was read from (None when built in memory).
    """

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def num_samples(self) -> int:
        return int(self.arrays["segment"].shape[0])

    @property
    def segment_ids(self) -> np.ndarray:
        """Distinct segment ids, sorted. Shape: (S,)."""
        return np.unique(self.arrays["segment"])

    @property
    def num_segments(self) -> int:
        return int(self.segment_ids.shape[0])

    def subset(self, idx: np.ndarray) -> "KernelDataset":
        """The samples at ``idx`` (a copy), same meta."""
        return KernelDataset({k: v[idx] for k, v in self.arrays.items()}, dict(self.meta), self.path)


def _locate(path: str | os.PathLike) -> tuple[Path, Path]:
    path = Path(path)
    if path.suffix == ".npz":
        return path, path.with_name(DATASET_JSON)
    return path / DATASET_NPZ, path / DATASET_JSON


def load_dataset(path: str | os.PathLike) -> KernelDataset:
    """Read and validate a dataset folder (or the path of its ``dataset.npz``).

    Raises :class:`BadInput` (one line) for a missing folder or file, unreadable JSON or NPZ, a
    missing column or a wrong shape."""
    npz_path, json_path = _locate(path)
    folder = npz_path.parent
    if not folder.is_dir():
        raise BadInput(f"dataset folder {folder} not found" if not folder.exists() else
                       f"--data {folder} is {describe_file(folder)}; give the folder `kresl collect` wrote")
    for p in (npz_path, json_path):
        if not p.is_file():
            raise BadInput(f"dataset {folder} has no {p.name}")
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadInput(f"{json_path}: not valid JSON ({type(exc).__name__})") from None
    if not isinstance(meta, dict):
        raise BadInput(f"{json_path}: expected a JSON object, got {type(meta).__name__}")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        kind = describe_file(npz_path)
        if kind != "a NumPy .npz archive":
            raise BadInput(f"{npz_path}: cannot read ({kind}, not the NumPy .npz archive that `kresl collect` "
                           "writes)") from None
        first = (str(exc).splitlines() or [""])[0][:100]
        raise BadInput(f"{npz_path}: cannot read ({type(exc).__name__}: {first})") from None
    return KernelDataset(validate_arrays(arrays, str(npz_path)), meta, folder)


def save_dataset(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict | None = None) -> Path:
    """Validate ``arrays`` and write the dataset folder ``path`` (each file atomically).

    ``meta["counts"]`` is filled in (samples, segments, envs). Returns the folder."""
    folder = Path(path)
    data = validate_arrays(arrays, str(folder))
    meta = dict(meta or {})
    meta["counts"] = {
        "samples": int(data["segment"].shape[0]),
        "segments": int(np.unique(data["segment"]).shape[0]),
        "envs": int(np.unique(data["env"]).shape[0]),
    }
    text = json.dumps(meta, indent=2) + "\n"
    atomic_write_via(folder / DATASET_NPZ, lambda tmp: np.savez_compressed(tmp, **data))
    atomic_write_text(folder / DATASET_JSON, text)
    return folder


def split_by_segments(segment: np.ndarray, val_fraction: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Hold out whole segments for validation.

    Args:
        segment: segment id of every sample. Shape: (M,).
        val_fraction: share of segments held out (rounded, at least 1, at most S - 1).
        seed: seeds the choice of held-out segments.

    Returns:
        (train_idx, val_idx), sorted sample indices. Shapes: (M_train,), (M_val,).
    """
    if not 0.0 < val_fraction < 1.0:
        raise BadInput(f"validation fraction must be in (0, 1), got {val_fraction}")
    ids = np.unique(segment)
    if ids.shape[0] < 2:
        raise BadInput(f"need at least 2 segments to hold out a validation split, dataset has {ids.shape[0]}")
    n_val = int(min(max(1, round(val_fraction * ids.shape[0])), ids.shape[0] - 1))
    rng = np.random.default_rng(seed)
    val_ids = rng.choice(ids, size=n_val, replace=False)
    is_val = np.isin(segment, val_ids)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def subsample_targets(segment: np.ndarray, idx: np.ndarray, num_targets: int, seed: int = 0) -> np.ndarray:
    """Keep the samples of ``num_targets`` whole segments among those at ``idx`` (seeded choice).

    Shapes: segment (M,), idx (K,) -> (K',), sorted."""
    ids = np.unique(segment[idx])
    if num_targets <= 0 or num_targets > ids.shape[0]:
        raise BadInput(f"cannot keep {num_targets} targets: the training split has {ids.shape[0]}")
    rng = np.random.default_rng(seed)
    keep = rng.choice(ids, size=num_targets, replace=False)
    return np.sort(idx[np.isin(segment[idx], keep)])


def torch_columns(data: KernelDataset, idx: np.ndarray | None = None, device="cpu") -> dict:
    """The kernel inputs and the label at ``idx`` as float32 torch tensors on ``device``.

    Keys: :data:`INPUT_COLUMNS` + ``feet``. Shapes: (K, ...) as in :data:`COLUMNS`."""
    import torch

    out = {}
    for name in (*INPUT_COLUMNS, LABEL_COLUMN):
        a = data.arrays[name] if idx is None else data.arrays[name][idx]
        out[name] = torch.as_tensor(np.ascontiguousarray(a, dtype=np.float32), device=device)
    return out
