"""``kresl analyze``: the paper's kernel analyses (PNG + JSON each)."""

from __future__ import annotations

from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp.cli.common import check_device, fail
from kresl_warp.errors import BadInput

_DEVICE_HELP = "Warp device: cpu or cuda:N"
_OUT_HELP = "Output folder (PNG + JSON)"

analyze_app = typer.Typer(help="Kernel analyses: velocity tracking, unseen gaits, height commands.",
                          no_args_is_help=True)


def _check_kernel(path: Path, variant: str | None = None) -> None:
    from kresl_warp.kernel.model import load_kernel

    try:
        model = load_kernel(str(path), "cpu")
    except BadInput as exc:
        fail(str(exc))
    if variant is not None and model.variant != variant:
        fail(f"{path} is a kernel-{model.variant}; this analysis needs kernel-{variant}")


@analyze_app.command("velocity")
def velocity(
    kernel: list[Path] = typer.Option([], "--kernel", help="Kernel checkpoint (repeat for several)"),
    mpc: bool = typer.Option(False, "--mpc", help="Include the MPC expert"),
    seconds: float = typer.Option(10.0, help="Seconds per command"),
    device: str = typer.Option("cpu", help=_DEVICE_HELP),
    out: Path = typer.Option(Path("runs/analysis"), help=_OUT_HELP),
) -> None:
    """Realised vs commanded velocity, one command varied and the others zero."""
    if not kernel and not mpc:
        fail("give at least one --kernel or --mpc")
    if not seconds > 3.0:
        fail(f"--seconds must be > 3 (3 s settle), got {seconds}")
    checks.number("--seconds", seconds, gt=3, le=3600)
    checks.out_dir(out)
    for k in kernel:
        _check_kernel(k)
    device = check_device(device)
    from kresl_warp.analysis import velocity_tracking

    ctrls = {("mpc"): "mpc"} if mpc else {}
    for k in kernel:
        ctrls[k.stem] = str(k)
    res = velocity_tracking(ctrls, seconds=seconds, device=device, out=out)
    for name, r in res["controllers"].items():
        typer.echo(f"{name}: falls {sum(r['fell'])}/{len(r['fell'])}")
    typer.echo(f"-> {out}/velocity_tracking.png, .json")


@analyze_app.command("gaits")
def gaits(
    kernel: Path = typer.Option(..., help="kernel-ind checkpoint (kresl fit-kernel --variant ind)"),
    seconds: float = typer.Option(10.0, help="Seconds each gait is driven"),
    device: str = typer.Option("cpu", help=_DEVICE_HELP),
    out: Path = typer.Option(Path("runs/analysis"), help=_OUT_HELP),
) -> None:
    """kernel-ind driving walk and bound (never seen in the trot data): contacts vs schedule."""
    _check_kernel(kernel, "ind")
    checks.number("--seconds", seconds, gt=0, le=3600)
    checks.out_dir(out)
    device = check_device(device)
    from kresl_warp.analysis import gait_transfer

    res = gait_transfer(str(kernel), seconds=seconds, device=device, out=out)
    for g, r in res["gaits"].items():
        typer.echo(f"{g}: fell {r['fell']}, moved {r['distance_x']:.2f} m, contacts agree {r['contact_agreement']:.0%}")


@analyze_app.command("ext")
def ext(
    kernel: Path = typer.Option(..., help="kernel-ext checkpoint (kresl fit-kernel --variant ext)"),
    device: str = typer.Option("cpu", help=_DEVICE_HELP),
    out: Path = typer.Option(Path("runs/analysis"), help=_OUT_HELP),
) -> None:
    """kernel-ext following ride-height and step-height commands."""
    _check_kernel(kernel, "ext")
    checks.out_dir(out)
    device = check_device(device)
    from kresl_warp.analysis import ext_following

    res = ext_following(str(kernel), device=device, out=out)
    r, s = res["ride_height"], res["step_height"]
    typer.echo("ride " + ", ".join(f"{c:.2f}->{h:.3f}" for c, h in zip(r["commanded"], r["realised_trunk_height"])))
    typer.echo("step " + ", ".join(f"{c:.2f}->{h:.3f}" for c, h in zip(s["commanded"], s["realised_foot_apex"])))
