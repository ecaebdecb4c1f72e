"""Policy files of ``kresl train``: build an rsl-rl actor, load one from a run, checkpoint or slim
policy file (``weights_only=True``), write slim policy files, export ONNX + TorchScript."""

from __future__ import annotations

import copy
import io
import os
from contextlib import redirect_stdout
from pathlib import Path

import torch

from kresl_warp.config import atomic_write_via
from kresl_warp.errors import BadInput
from kresl_warp.training.config import BEST_POLICY, CHECKPOINT, RUN_KIND, TrainConfig, rsl_rl_config


def _atomic_torch_save(obj, path: Path) -> None:
    atomic_write_via(path, lambda tmp: torch.save(obj, tmp))



def build_actor(rsl_cfg: dict, obs_dim: int, num_actions: int, device: str = "cpu"):
    """An rsl-rl actor ``MLPModel`` as ``rsl_cfg`` describes it (weights untrained)."""
    from tensordict import TensorDict

    from rsl_rl.utils import resolve_callable

    actor_cfg = copy.deepcopy(rsl_cfg["actor"])
    cls = resolve_callable(actor_cfg.pop("class_name"))
    obs = TensorDict({"policy": torch.zeros(1, obs_dim)}, batch_size=[1])
    return cls(obs, {"actor": ["policy"]}, "actor", num_actions, **actor_cfg).to(device)


POLICY_KIND = "kresl-policy"
"""``format`` of a slim policy file (actor weights + its rsl-rl config), see :func:`save_policy`."""


POLICY_EXPECTED = f"a `kresl train` run folder, its {CHECKPOINT}, checkpoints/iter_*.pt or {BEST_POLICY}"
"""The policy files :func:`load_policy` reads (``policy.pt`` and ``policy.onnx`` are exports for
deployment: TorchScript would run code from the file, so kresl does not load them)."""


def _load_weights(path: Path, device: str) -> dict:
    """``torch.load(path, weights_only=True)``; a missing, corrupt or foreign file is a :class:`BadInput`
    that says what the file is and which one to pass."""
    from kresl_warp.checks import describe_file, unreadable

    if not path.exists():
        raise BadInput(f"policy checkpoint {path} does not exist")
    kind = describe_file(path)
    if kind in ("a TorchScript archive", "an ONNX model"):
        run = path.parent if (path.parent / CHECKPOINT).is_file() else None
        use = f"pass {run} (or {run / BEST_POLICY})" if run is not None else f"pass {POLICY_EXPECTED}"
        raise BadInput(f"{path} is {kind}, the deployment export of `kresl train`, which kresl does not load; {use}")
    if not path.is_file():
        raise BadInput(f"{path} is {kind}; expected {POLICY_EXPECTED}")
    try:
        obj = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # truncated zip, refused pickle, ...
        raise unreadable(path, "checkpoint", POLICY_EXPECTED, exc) from None
    if not isinstance(obj, dict) or obj.get("format") not in (RUN_KIND, POLICY_KIND):
        raise BadInput(f"{path} is not a kresl train checkpoint or policy file; expected {POLICY_EXPECTED}")
    return obj


def policy_state(path: str | os.PathLike, device: str = "cpu") -> tuple[dict, dict, Path]:
    """(rsl-rl config, actor state dict, file) of a ``kresl train`` checkpoint (``checkpoint.pt`` or
    its run directory) or of a slim policy file, loaded with ``weights_only=True``."""
    ckpt, path = _load_checkpoint(path, device)
    return ckpt["rsl_rl_cfg"], _actor_state(ckpt), path


def _load_checkpoint(path: str | os.PathLike, device: str = "cpu") -> tuple[dict, Path]:
    """(contents, file) of a checkpoint, its run directory or a slim policy file."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    return _load_weights(path, device), path


def _actor_state(ckpt: dict) -> dict:
    return ckpt["actor_state_dict"] if ckpt["format"] == POLICY_KIND else ckpt["alg"]["actor_state_dict"]


def _load_actor_state(actor, state: dict, path: Path) -> None:
    try:
        actor.load_state_dict(state)
    except RuntimeError as exc:
        raise BadInput(f"{path}: actor weights do not match its config ({str(exc).splitlines()[0]})") from None


def load_policy(path: str | os.PathLike, device: str = "cpu"):
    """The actor of a ``kresl train`` checkpoint (``checkpoint.pt`` or its run directory) or of a
    slim policy file (:func:`save_policy`), in eval mode. Loaded with ``weights_only=True``.

    Returns an rsl-rl ``MLPModel``; ``policy(TensorDict({"policy": obs}))`` gives the
    deterministic actions (num_envs, 12).
    """
    from kresl_warp.envs.observation import OBS_DIM

    rsl_cfg, state, path = policy_state(path, device)
    actor = build_actor(rsl_cfg, OBS_DIM, 12, device)
    _load_actor_state(actor, state, path)
    return actor.eval()


ACTOR_SHAPE_KEYS = ("class_name", "hidden_dims", "activation", "obs_normalization")
"""The actor settings a ``--init`` policy must share with the run (the initial std may differ)."""


def check_init_policy(path: str | os.PathLike, cfg: TrainConfig) -> Path:
    """The file of a ``--init`` policy whose actor fits ``cfg``'s; else one-line :class:`BadInput`."""
    rsl_cfg, _, path = policy_state(path)
    have, want = rsl_cfg.get("actor", {}), rsl_rl_config(cfg)["actor"]
    diff = [k for k in ACTOR_SHAPE_KEYS if have.get(k) != want[k]]
    if diff:
        shown = ", ".join(f"{k} {have.get(k)} (the run: {want[k]})" for k in diff)
        raise BadInput(f"--init: the actor in {path} differs from the {cfg.preset} preset's: {shown}")
    return path


def save_policy(checkpoint: str | os.PathLike, dst: str | os.PathLike, meta: dict | None = None) -> Path:
    """Write the actor of a training checkpoint as a slim policy file (no optimizer, no critic),
    atomically. Its ``meta`` says where the actor came from: the checkpoint's iteration, env steps
    and wall time and the file (a slim policy keeps its own), updated by ``meta``. Returns ``dst``."""
    ckpt, path = _load_checkpoint(checkpoint)
    return _write_policy(dst, ckpt["rsl_rl_cfg"], _actor_state(ckpt), {**_origin(ckpt, path), **(meta or {})})


def _origin(ckpt: dict, path: Path) -> dict:
    """Where a checkpoint's actor came from: a slim policy's own ``meta``, else the checkpoint's
    iteration, env steps, wall time and file name."""
    if ckpt["format"] == POLICY_KIND:
        return dict(ckpt.get("meta") or {})
    return {"iteration": int(ckpt["iteration"]), "env_steps": int(ckpt["env_steps"]),
            "wall_s": round(float(ckpt["wall_s"]), 3), "from": path.name}


def _write_policy(dst: str | os.PathLike, rsl_rl_cfg: dict, actor_state: dict, meta: dict | None) -> Path:
    """Write a slim policy file (the format :func:`load_policy` reads) atomically. Returns ``dst``."""
    dst = Path(dst)
    _atomic_torch_save({"format": POLICY_KIND, "rsl_rl_cfg": rsl_rl_cfg, "meta": meta or {},
                        "actor_state_dict": actor_state}, dst)
    return dst


def export_policy(actor, out_dir: Path) -> tuple[Path, Path]:
    """Write ``policy.onnx`` (input ``obs`` (B, 54), output ``actions`` (B, 12), dynamic batch) and
    ``policy.pt`` (TorchScript) into ``out_dir``, atomically. Returns their paths."""
    import warnings

    from kresl_warp.envs.observation import OBS_DIM

    import inspect

    # rsl-rl-lib 5.5.1 takes ``verbose``, 5.5.2 takes no argument
    kw = {"verbose": False} if "verbose" in inspect.signature(actor.as_onnx).parameters else {}
    onnx_model = actor.as_onnx(**kw).to("cpu").eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit: asked for, still works
        jit_model = torch.jit.script(actor.as_jit().to("cpu").eval())

    def write_onnx(tmp: str) -> None:
        kw = dict(input_names=["obs"], output_names=["actions"], opset_version=18,
                  dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}})
        with warnings.catch_warnings(), redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            try:  # the TorchScript-based exporter: fast and quiet
                torch.onnx.export(onnx_model, (torch.zeros(1, OBS_DIM),), tmp, dynamo=False, **kw)
            except Exception:  # a torch without it: the dynamo exporter
                torch.onnx.export(onnx_model, (torch.zeros(1, OBS_DIM),), tmp, dynamo=True, **kw)

    onnx_path, jit_path = out_dir / "policy.onnx", out_dir / "policy.pt"
    atomic_write_via(onnx_path, write_onnx)
    atomic_write_via(jit_path, lambda tmp: jit_model.save(tmp))
    return onnx_path, jit_path


def average_policies(sources: list[str | os.PathLike], dst: str | os.PathLike,
                     weights: list[float] | None = None, meta: dict | None = None) -> Path:
    """Write the weighted average of several actors as one slim policy file, atomically: a "model
    soup" (Wortsman et al. 2022), for fine-tunes of one policy, which keeps what each of them learned.

    The actors must share their rsl-rl actor config. Network weights and the action std are averaged
    with ``weights`` (default equal; finite, >= 0, not all 0; normalised here); the observation
    normaliser becomes the mixture of the sources' statistics (weighted mean of the means, variance
    of the mixture, std its root), its sample count the largest. The file's ``meta`` lists each
    source with its weight and its own ``meta``. Returns ``dst``.
    """
    if len(sources) < 2:
        raise BadInput(f"averaging needs at least two policies, got {len(sources)}")
    w = [1.0] * len(sources) if weights is None else [float(x) for x in weights]
    if len(w) != len(sources):
        raise BadInput(f"{len(w)} weights for {len(sources)} policies")
    if not all(0.0 <= x < float("inf") for x in w) or sum(w) <= 0.0:
        raise BadInput(f"weights must be finite, >= 0 and not all 0, got {w}")
    w = [x / sum(w) for x in w]
    ckpts = [_load_checkpoint(p) for p in sources]
    cfg0, path0 = ckpts[0][0]["rsl_rl_cfg"], ckpts[0][1]
    states = [_actor_state(c) for c, _ in ckpts]
    for (ckpt, path), state in zip(ckpts[1:], states[1:]):
        same = ckpt["rsl_rl_cfg"].get("actor") == cfg0.get("actor") and state.keys() == states[0].keys()
        if not same or any(state[k].shape != v.shape for k, v in states[0].items()):
            raise BadInput(f"{path} and {path0} hold different actors; only policies of one actor config average")
    avg = {}
    for key, ref in states[0].items():
        stack = torch.stack([s[key].double() for s in states])
        if ref.is_floating_point():
            avg[key] = torch.tensordot(torch.tensor(w, dtype=torch.float64), stack, dims=1).to(ref.dtype)
        else:  # the normaliser's sample count
            avg[key] = stack.max(dim=0).values.to(ref.dtype)
    norm = "obs_normalizer."
    if norm + "_var" in avg:
        mean = avg[norm + "_mean"].double()
        var = sum(wi * (s[norm + "_var"].double() + (s[norm + "_mean"].double() - mean) ** 2) for wi, s in zip(w, states))
        dtype = states[0][norm + "_var"].dtype
        avg[norm + "_var"], avg[norm + "_std"] = var.to(dtype), var.sqrt().to(dtype)
    origin = {"averaged": [{"file": str(path), "weight": round(wi, 6), **_origin(ckpt, path)}
                           for wi, (ckpt, path) in zip(w, ckpts)]}
    return _write_policy(dst, cfg0, avg, {**origin, **(meta or {})})
