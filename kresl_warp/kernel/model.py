"""The kernel: an MLP prior from commands and gait phases to 12 foot targets (SPEC "Kernel").

Three variants share one class and one forward signature, so the simulator can drive any of
them the same way::

    feet = kernel(v_cmd, yaw_cmd, phase_norm, step_height, ride_height)   # (B, 12)

=========  =====================================================================  ===  ===
variant    one network row                                                        in   out
=========  =====================================================================  ===  ===
``base``   v_cmd (2), yaw_cmd (1), phase_norm of FR, FL, RR, RL (4)                7   12
``ind``    v_cmd (2), yaw_cmd (1), one leg's phase_norm (1), one-hot leg id (4)    8    3
``ext``    base row + step_height (1) + ride_height (1)                             9   12
=========  =====================================================================  ===  ===

``ind`` runs one row per leg: a batch of B robots becomes 4B rows (row ``4 b + leg``) whose
3-vectors are reassembled into (B, 12). Inputs a variant does not use are ignored.

Feet are foot-target positions in the trunk frame, (x, y, z) per leg in the order FR, FL, RR, RL
[m]. Inputs and outputs are normalised inside the model with the training split's mean and std,
stored as buffers, so a checkpoint is self-contained.

Checkpoint (``torch.save`` of a plain dict, loadable with ``weights_only=True``)::

    {"format": "kresl-kernel", "version": 1,
     "arch": {"variant", "hidden", "depth", "dropout"},
     "state_dict": {name: tensor}, "meta": JSON-able dict}
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from kresl_warp.checks import require_file, unreadable
from kresl_warp.errors import BadInput

KERNEL_EXPECTED = "the kernel.pt that `kresl fit-kernel` writes"
from kresl_warp.config import atomic_write_via

VARIANTS = ("base", "ind", "ext")
"""Kernel variants (SPEC)."""
IN_DIM = {"base": 7, "ind": 8, "ext": 9}
"""Width of one network input row per variant."""
OUT_DIM = {"base": 12, "ind": 3, "ext": 12}
"""Width of one network output row per variant."""
NUM_LEGS = 4

CHECKPOINT_FORMAT = "kresl-kernel"
CHECKPOINT_VERSION = 1
_STD_FLOOR = 1e-6
"""A feature or label whose training std is below this is left unscaled (std stored as 1)."""


class SparseDropout(nn.Module):
    """``nn.Dropout`` for tiny rates, drawing the dropped elements instead of a full mask.

    Each element is zeroed with probability ``p`` and survivors are scaled by ``1 / (1 - p)``,
    as in ``nn.Dropout``: the number of dropped elements is drawn from Binomial(numel, p) and
    their positions uniformly (a repeated position is dropped once; at p = 5e-6 and a 200 x 256
    batch that happens with probability ~1e-5). At the paper's 5e-6 a full Bernoulli mask costs
    as much as the layer's matmul on a CPU; this costs one scale. Falls back to ``F.dropout``
    when more than :attr:`max_sparse` drops are expected. Identity in eval mode."""

    max_sparse = 64.0

    def __init__(self, p: float):
        super().__init__()
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        n = x.numel()
        if n * self.p > self.max_sparse:
            return nn.functional.dropout(x, self.p, True)
        k = int(torch.binomial(torch.tensor(float(n)), torch.tensor(self.p)))
        y = x * (1.0 / (1.0 - self.p))
        if k:
            mask = torch.ones(n, dtype=x.dtype, device=x.device)
            mask[torch.randint(n, (k,), device=x.device)] = 0.0
            y = y * mask.view_as(x)
        return y

    def extra_repr(self) -> str:
        return f"p={self.p}"


def check_variant(variant: str) -> str:
    """Return ``variant`` if it is one of :data:`VARIANTS`, else raise :class:`BadInput`."""
    if variant not in VARIANTS:
        raise BadInput(f"unknown kernel variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    return variant


def resolve_device(device: str) -> torch.device:
    """Validate a torch device name ('cpu', 'cuda', 'cuda:N') against this machine.

    Raises :class:`BadInput` (one line) for a malformed or unavailable device."""
    name = "cuda:0" if device == "cuda" else device
    if name != "cpu" and not (name.startswith("cuda:") and name[5:].isdigit()):
        raise BadInput(f"unknown device {device!r}; use 'cpu' or 'cuda:N'")
    if name.startswith("cuda"):
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if int(name[5:]) >= count:
            raise BadInput(f"device {name} is not available to torch on this machine ({count} CUDA devices)")
    return torch.device(name)


def _check_batch(name: str, x: torch.Tensor, shape: tuple[int, ...]) -> None:
    if tuple(x.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(x.shape)}")


def kernel_features(
    variant: str,
    v_cmd,
    yaw_cmd,
    phase_norm,
    step_height=None,
    ride_height=None,
    *,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Raw (un-normalised) network input rows for ``variant``.

    Args:
        v_cmd: planar velocity command (vx, vy) [m/s]. Shape: (B, 2).
        yaw_cmd: yaw-rate command [rad/s]. Shape: (B,) (or (B, 1)).
        phase_norm: normalised phases of FR, FL, RR, RL (stance (0, 1), swing [1, 2]). Shape: (B, 4).
        step_height: step-height command [m], used by ``ext`` only. Shape: (B,).
        ride_height: ride-height command [m], used by ``ext`` only. Shape: (B,).
        device: where the rows are built; defaults to ``v_cmd``'s device.

    Returns:
        float32 rows. Shape: (B, IN_DIM[variant]) for base/ext, (4 B, 8) for ind (row 4 b + leg).
    """
    check_variant(variant)
    if device is None:
        device = v_cmd.device if isinstance(v_cmd, torch.Tensor) else "cpu"
    f32 = dict(dtype=torch.float32, device=device)
    v = torch.as_tensor(v_cmd, **f32)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ValueError(f"v_cmd: expected shape (B, 2), got {tuple(v.shape)}")
    b = v.shape[0]
    yaw = torch.as_tensor(yaw_cmd, **f32)
    _check_batch("yaw_cmd", yaw.reshape(-1), (b,))
    yaw = yaw.reshape(b, 1)
    ph = torch.as_tensor(phase_norm, **f32)
    _check_batch("phase_norm", ph, (b, NUM_LEGS))
    if variant == "base":
        return torch.cat([v, yaw, ph], dim=1)
    if variant == "ext":
        if step_height is None or ride_height is None:
            raise ValueError("kernel-ext needs step_height and ride_height")
        sh = torch.as_tensor(step_height, **f32)
        rh = torch.as_tensor(ride_height, **f32)
        _check_batch("step_height", sh.reshape(-1), (b,))
        _check_batch("ride_height", rh.reshape(-1), (b,))
        return torch.cat([v, yaw, ph, sh.reshape(b, 1), rh.reshape(b, 1)], dim=1)
    cmd = torch.cat([v, yaw], dim=1).repeat_interleave(NUM_LEGS, dim=0)  # (4B, 3)
    leg = torch.eye(NUM_LEGS, **f32).repeat(b, 1)  # (4B, 4)
    return torch.cat([cmd, ph.reshape(b * NUM_LEGS, 1), leg], dim=1)


def feet_to_rows(variant: str, feet: torch.Tensor) -> torch.Tensor:
    """Labels (B, 12) -> network output rows: (B, 12) for base/ext, (4 B, 3) for ind."""
    check_variant(variant)
    return feet.reshape(-1, 3) if variant == "ind" else feet


def rows_to_feet(variant: str, rows: torch.Tensor) -> torch.Tensor:
    """Network output rows -> feet. Shape: (B, 12)."""
    check_variant(variant)
    return rows.reshape(-1, 3 * NUM_LEGS)


class KernelMLP(nn.Module):
    """The kernel MLP: ``depth`` hidden layers of ``hidden`` units, ReLU, dropout, no batch norm.

    Attributes:
        variant: 'base' | 'ind' | 'ext'.
        in_mean, in_std: input-row normalisation (training split). Shape: (IN_DIM[variant],).
        out_mean, out_std: output-row normalisation (training split) [m]. Shape: (OUT_DIM[variant],).
        meta: JSON-able dict read from / written to the checkpoint (fit config, data, scores).
    """

    def __init__(self, variant: str = "base", hidden: int = 256, depth: int = 4, dropout: float = 5e-6):
        super().__init__()
        check_variant(variant)
        if not (isinstance(hidden, int) and hidden > 0 and isinstance(depth, int) and depth > 0):
            raise ValueError(f"hidden and depth must be positive integers, got {hidden}, {depth}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.variant = variant
        self.hidden = hidden
        self.depth = depth
        self.dropout = float(dropout)
        self.in_dim = IN_DIM[variant]
        self.out_dim = OUT_DIM[variant]
        layers: list[nn.Module] = []
        width = self.in_dim
        for _ in range(depth):
            layers += [nn.Linear(width, hidden), nn.ReLU(), SparseDropout(self.dropout)]
            width = hidden
        layers.append(nn.Linear(width, self.out_dim))
        self.net = nn.Sequential(*layers)
        self.register_buffer("in_mean", torch.zeros(self.in_dim))
        self.register_buffer("in_std", torch.ones(self.in_dim))
        self.register_buffer("out_mean", torch.zeros(self.out_dim))
        self.register_buffer("out_std", torch.ones(self.out_dim))
        self.meta: dict[str, Any] = {}

    def arch(self) -> dict[str, Any]:
        """Constructor arguments, as stored in the checkpoint."""
        return {"variant": self.variant, "hidden": self.hidden, "depth": self.depth, "dropout": self.dropout}

    @torch.no_grad()
    def set_normalization(self, x_rows: torch.Tensor, y_rows: torch.Tensor) -> None:
        """Set the buffers from training rows. Shapes: (N, in_dim), (N, out_dim)."""
        for rows, mean, std in ((x_rows, self.in_mean, self.in_std), (y_rows, self.out_mean, self.out_std)):
            r = rows.detach().to(torch.float64)
            m, s = r.mean(dim=0), r.std(dim=0, unbiased=False)
            s = torch.where(s < _STD_FLOOR, torch.ones_like(s), s)
            mean.copy_(m.to(mean))
            std.copy_(s.to(std))

    def features(self, v_cmd, yaw_cmd, phase_norm, step_height=None, ride_height=None) -> torch.Tensor:
        """Raw input rows on the model's device; see :func:`kernel_features`."""
        return kernel_features(
            self.variant, v_cmd, yaw_cmd, phase_norm, step_height, ride_height, device=self.in_mean.device
        )

    def normalize_inputs(self, x_rows: torch.Tensor) -> torch.Tensor:
        return (x_rows - self.in_mean) / self.in_std

    def normalize_labels(self, y_rows: torch.Tensor) -> torch.Tensor:
        return (y_rows - self.out_mean) / self.out_std

    def denormalize_labels(self, y_norm: torch.Tensor) -> torch.Tensor:
        return y_norm * self.out_std + self.out_mean

    def predict_rows(self, x_rows: torch.Tensor) -> torch.Tensor:
        """Raw input rows -> output rows in metres. Shape: (N, in_dim) -> (N, out_dim)."""
        return self.denormalize_labels(self.net(self.normalize_inputs(x_rows)))

    def forward(self, v_cmd, yaw_cmd, phase_norm, step_height=None, ride_height=None) -> torch.Tensor:
        """Foot targets in the trunk frame [m], legs FR, FL, RR, RL. Shape: (B, 12).

        Shapes: v_cmd (B, 2), yaw_cmd (B,), phase_norm (B, 4), step_height (B,), ride_height (B,);
        step_height and ride_height may be None except for ``ext``."""
        x = self.features(v_cmd, yaw_cmd, phase_norm, step_height, ride_height)
        return rows_to_feet(self.variant, self.predict_rows(x))


def _json_roundtrip(meta: dict | None) -> dict:
    try:
        out = json.loads(json.dumps(meta or {}, allow_nan=True))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"checkpoint meta must be JSON-able: {exc}") from None
    if not isinstance(out, dict):
        raise ValueError("checkpoint meta must be a dict")
    return out


def save_kernel(model: KernelMLP, path: str | os.PathLike, meta: dict | None = None) -> None:
    """Write ``model`` (arch, weights, normalisation buffers) and ``meta`` to ``path`` atomically.

    ``meta`` defaults to ``model.meta``; it must be JSON-able."""
    path = Path(path)
    meta = _json_roundtrip(model.meta if meta is None else meta)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "arch": model.arch(),
        "state_dict": {k: v.detach().to("cpu").clone() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    atomic_write_via(path, lambda tmp: torch.save(payload, tmp))


def _one_line(exc: BaseException, limit: int = 120) -> str:
    text = str(exc).strip().splitlines()
    first = text[0].strip() if text else ""
    first = first[:limit] + ("..." if len(first) > limit else "")
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def load_kernel(path: str | os.PathLike, device: str | torch.device = "cpu") -> KernelMLP:
    """Read a checkpoint written by :func:`save_kernel`; the model is returned in eval mode.

    Raises :class:`BadInput` (one line) for a missing, corrupt or foreign file, or one whose
    variant, keys or tensor shapes do not match a kernel."""
    path = Path(path)
    dev = resolve_device(device) if isinstance(device, str) else device
    require_file(path, "kernel checkpoint", KERNEL_EXPECTED, inside="kernel.pt")
    try:
        obj = torch.load(path, map_location=dev, weights_only=True)
    except Exception as exc:  # corrupt zip, pickle refused by weights_only, truncated file, ...
        raise unreadable(path, "kernel checkpoint", KERNEL_EXPECTED, exc) from None
    bad = f"{path} is not a kresl kernel checkpoint"
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise BadInput(f"{bad} (foreign file: {type(obj).__name__} without format {CHECKPOINT_FORMAT!r})")
    if obj.get("version") != CHECKPOINT_VERSION:
        raise BadInput(f"{bad} (unsupported version {obj.get('version')!r}; expected {CHECKPOINT_VERSION})")
    for key, kind in (("arch", dict), ("state_dict", dict), ("meta", dict)):
        if not isinstance(obj.get(key), kind):
            raise BadInput(f"{bad} (missing or malformed {key!r})")
    arch = obj["arch"]
    if set(arch) != {"variant", "hidden", "depth", "dropout"}:
        raise BadInput(f"{bad} (arch keys {sorted(arch)})")
    if arch["variant"] not in VARIANTS:
        raise BadInput(f"{bad} (unknown variant {arch['variant']!r})")
    try:
        model = KernelMLP(arch["variant"], int(arch["hidden"]), int(arch["depth"]), float(arch["dropout"]))
    except (TypeError, ValueError) as exc:
        raise BadInput(f"{bad} (bad arch: {_one_line(exc)})") from None
    if arch["hidden"] != model.hidden or arch["depth"] != model.depth:
        raise BadInput(f"{bad} (bad arch {arch})")
    expected = model.state_dict()
    state = obj["state_dict"]
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        detail = f"missing {missing[:3]}" if missing else f"unexpected {unexpected[:3]}"
        raise BadInput(f"{bad} (state_dict keys: {detail})")
    for name, ref in expected.items():
        t = state[name]
        if not isinstance(t, torch.Tensor) or not t.is_floating_point():
            raise BadInput(f"{bad} ({name} is not a float tensor)")
        if tuple(t.shape) != tuple(ref.shape):
            raise BadInput(f"{bad} ({name} has shape {tuple(t.shape)}, expected {tuple(ref.shape)})")
        if not bool(torch.isfinite(t).all()):
            raise BadInput(f"{bad} ({name} holds non-finite values)")
    std_ok = all(bool((state[n] > 0).all()) for n in ("in_std", "out_std"))
    if not std_ok:
        raise BadInput(f"{bad} (normalisation std must be > 0)")
    model.load_state_dict({k: v.to(torch.float32) for k, v in state.items()})
    model.meta = obj["meta"]
    return model.to(dev).eval()


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = [
    "VARIANTS",
    "IN_DIM",
    "OUT_DIM",
    "KernelMLP",
    "check_variant",
    "resolve_device",
    "kernel_features",
    "feet_to_rows",
    "rows_to_feet",
    "save_kernel",
    "load_kernel",
    "count_parameters",
]
