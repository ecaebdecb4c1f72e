"""Shared CLI plumbing: one-line errors with exit code 2, device checks, output folders."""

from __future__ import annotations

from pathlib import Path

import typer

from kresl_warp.errors import BadInput

__all__ = ["BadInput", "fail", "check_device", "check_out_file", "run_guarded"]


def fail(message: str) -> None:
    """Print ``error: message`` on stderr and exit with code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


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


def check_out_file(path: Path, force: bool) -> None:
    """Refuse to overwrite an existing output unless ``--force``."""
    if path.exists() and not force:
        fail(f"{path} exists; pass --force to overwrite it")


def run_guarded(fn, *args, **kwargs):
    """Call ``fn``; turn :class:`BadInput` into a one-line error with exit code 2."""
    try:
        return fn(*args, **kwargs)
    except BadInput as exc:
        fail(str(exc))

