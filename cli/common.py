"""Shared CLI plumbing: one-line errors with exit code 2, device checks, output folders."""

from __future__ import annotations

import functools
from pathlib import Path

import typer

from kresl_warp.errors import BAD_INPUT_EXIT, INTERRUPTED_EXIT, BadInput

__all__ = ["BadInput", "fail", "check_device", "check_out_file", "run_guarded", "guard", "guard_app",
           "interrupted", "BUFFERS", "check_buffers", "size_buffers", "ENGINE_HELP", "check_engine", "apply_engine"]

BUFFERS = ("cpu", "newton")
"""``--buffers``: MuJoCo-Warp's contact and constraint buffers sized for the CPU, or Newton's estimate."""


def fail(message: str) -> None:
    """Print ``error: message`` on stderr and exit with code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=BAD_INPUT_EXIT)


def check_device(device: str) -> str:
    """Validate a Warp device name ('cpu', 'cuda', 'cuda:N') against what this machine has."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    if device == "cuda":
        device = "cuda:0"
    if device != "cpu" and not (device.startswith("cuda:") and device[5:].isdigit()):
        fail(f"unknown device {device!r}; use 'cpu' or 'cuda:N'")
    if device.startswith("cuda"):
        names = [str(d) for d in wp.get_cuda_devices()]
        if device not in names:
            have = ", ".join(names) or "none"
            fail(f"device {device} is not available on this machine (CUDA devices: {have})")
    return device


def check_buffers(buffers: str | None) -> None:
    """Refuse an unknown ``--buffers`` value."""
    if buffers is not None and buffers not in BUFFERS:
        raise BadInput(f"--buffers must be one of {', '.join(BUFFERS)}, got {buffers!r}")


def size_buffers(sim, buffers: str | None, device: str, *, evaluation: bool = False) -> None:
    """Apply ``--buffers`` to a :class:`~kresl_warp.sim.SimConfig`: ``cpu`` (the default on the CPU)
    fills the contact slots and constraint rows it leaves to Newton (:func:`~kresl_warp.sim.size_for_cpu`,
    with ``CPU_EVAL_NJMAX`` rows for ``evaluation``); ``newton`` (the default on GPUs) leaves them."""
    check_buffers(buffers)
    if (buffers or ("cpu" if device == "cpu" else "newton")) == "cpu":
        from kresl_warp.sim import CPU_EVAL_NJMAX, CPU_NJMAX, size_for_cpu

        size_for_cpu(sim, njmax=CPU_EVAL_NJMAX if evaluation else CPU_NJMAX)


ENGINE_HELP = ("Physics library stepping the MuJoCo model: mujoco-warp (default, any device) or mujoco-c "
               "(MuJoCo's C library over all envs on the CPU's cores, CPU only; env.sim.threads sets the threads)")
"""Help of ``--engine`` (``kresl train``, ``kresl eval``)."""


def check_engine(engine: str | None) -> None:
    """Refuse an unknown ``--engine`` value."""
    from kresl_warp.config import ENGINES

    if engine is not None and engine not in ENGINES:
        raise BadInput(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")


def apply_engine(sim, engine: str | None, device: str) -> None:
    """Apply ``--engine`` (``None``: keep the config's) to a :class:`~kresl_warp.sim.SimConfig` and
    refuse the MuJoCo C engine off the CPU."""
    check_engine(engine)
    if engine is not None:
        sim.engine = engine
    if sim.engine == "mujoco-c" and device != "cpu":
        raise BadInput(f"the mujoco-c engine runs on the CPU only, not on {device}; drop --engine or use --device cpu")


def check_out_file(path: Path, force: bool) -> None:
    """Refuse a folder, an existing file (unless ``--force``) or an unwritable place as an output file."""
    from kresl_warp import checks

    run_guarded(checks.out_file, path, force)


def run_guarded(fn, *args, **kwargs):
    """Call ``fn``; turn :class:`BadInput` into a one-line error with exit code 2."""
    try:
        return fn(*args, **kwargs)
    except BadInput as exc:
        fail(str(exc))



def interrupted(message: str) -> None:
    """Ctrl-C: print ``interrupted: message`` (what was saved) on stderr and exit with code 130."""
    typer.echo(f"interrupted: {message}", err=True)
    raise typer.Exit(code=INTERRUPTED_EXIT)


def guard(fn):
    """Wrap a command: a :class:`BadInput` from anywhere in it becomes one ``error:`` line and exit
    code 2; a Ctrl-C the command does not handle itself, one ``interrupted:`` line and exit 130."""
    if getattr(fn, "_kresl_guarded", False):
        return fn

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except BadInput as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            interrupted("stopped before anything was saved")

    wrapper._kresl_guarded = True
    return wrapper


def guard_app(app: typer.Typer) -> typer.Typer:
    """:func:`guard` every command of ``app`` and of its sub-apps (Typer reads the signature
    through ``functools.wraps``, so options and help stay as declared)."""
    for info in app.registered_commands:
        info.callback = guard(info.callback)
    for group in app.registered_groups:
        guard_app(group.typer_instance)
    return app
