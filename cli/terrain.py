"""``kresl terrain``: list the terrains, plot one (height map + 3-D view), export its mesh.

Every command takes ``--set key=value`` (repeatable) to override a terrain parameter; an unknown
terrain, an unknown key or a non-numeric value is a one-line error with exit code 2.

    kresl terrain list
    kresl terrain show stairs --out stairs.png --set rise=0.05
    kresl terrain export sinusoidal --out sinusoidal.glb
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import typer

from kresl_warp.cli.common import check_out_file, fail
from kresl_warp.errors import BadInput

terrain_app = typer.Typer(
    help="Terrains: list them, plot one (height map and 3-D view), export its mesh (.obj/.stl/.glb/.ply).",
    no_args_is_help=True,
    add_completion=False,
)

EXPORT_SUFFIXES = (".obj", ".stl", ".glb", ".ply")
"""Mesh formats ``export`` writes (through trimesh)."""
PLOT_SUFFIXES = (".png", ".pdf", ".svg")
"""Figure formats ``show`` writes (through matplotlib)."""
VIEWS = ("both", "heightmap", "mesh")

_SET_HELP = "Override a parameter, key=value (repeatable); see `kresl terrain list` for the keys."


def _build(name: str, sets: list[str] | None):
    from kresl_warp.terrains import make_terrain, parse_set_options

    try:
        return make_terrain(name, parse_set_options(sets))
    except BadInput as exc:
        fail(str(exc))


def _check_suffix(out: Path, allowed: tuple[str, ...], what: str) -> None:
    if out.suffix.lower() not in allowed:
        fail(f"{what} must end in {', '.join(allowed)}, got {out.name!r}")


@terrain_app.command("list")
def list_terrains() -> None:
    """List the terrains, what each is, and its parameters with their defaults."""
    from rich.console import Console
    from rich.table import Table

    from kresl_warp.terrains import TERRAINS

    table = Table(title="kresl terrains", show_lines=True)
    table.add_column("name", style="bold")
    table.add_column("what it is")
    table.add_column("parameters (--set key=value)")
    for name, cls in TERRAINS.items():
        params = "  ".join(f"{f.name}={getattr(cls.Params(), f.name)}" for f in dataclasses.fields(cls.Params))
        table.add_row(name, cls.summary, params)
    Console(width=160).print(table)


@terrain_app.command("show")
def show(
    name: str = typer.Argument(..., help="Terrain name (see `kresl terrain list`)."),
    out: Path = typer.Option(..., "--out", "-o", help="Figure file (.png, .pdf or .svg)."),
    sets: list[str] = typer.Option(None, "--set", help=_SET_HELP),
    view: str = typer.Option("both", "--view", help="heightmap, mesh (3-D surface) or both."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Plot a terrain: its height map (spawn points marked) and/or a 3-D view of the surface."""
    terrain = _build(name, sets)
    _check_suffix(out, PLOT_SUFFIXES, "--out")
    if view not in VIEWS:
        fail(f"--view must be one of {', '.join(VIEWS)}, got {view!r}")
    check_out_file(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_terrain(terrain, out, view)
    typer.echo(f"wrote {out}")


@terrain_app.command("export")
def export(
    name: str = typer.Argument(..., help="Terrain name (see `kresl terrain list`)."),
    out: Path = typer.Option(..., "--out", "-o", help="Mesh file (.obj, .stl, .glb or .ply)."),
    sets: list[str] = typer.Option(None, "--set", help=_SET_HELP),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Export a terrain's mesh (world frame, z up, metres; moving parts in their rest pose)."""
    terrain = _build(name, sets)
    _check_suffix(out, EXPORT_SUFFIXES, "--out")
    check_out_file(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    mesh = terrain.mesh()
    mesh.export(out)
    typer.echo(f"wrote {out} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)")


def plot_terrain(terrain, out: Path, view: str = "both", max_samples: int = 500) -> None:
    """Write a figure of ``terrain``: height map (``height_at`` on a grid) and/or a 3-D surface."""
    from matplotlib.figure import Figure

    x0, x1, y0, y1 = terrain.bounds()
    step = max(x1 - x0, y1 - y0) / max_samples
    xs = np.arange(x0, x1 + 0.5 * step, step)
    ys = np.arange(y0, y1 + 0.5 * step, step)
    gx, gy = np.meshgrid(xs, ys)
    gz = terrain.height_at(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    spawn = terrain.spawn_points()

    panels = ["heightmap", "mesh"] if view == "both" else [view]
    fig = Figure(figsize=(6.5 * len(panels), 5.5), layout="constrained")
    fig.suptitle(f"{terrain.name}: {terrain.summary}", fontsize=10)
    for i, panel in enumerate(panels):
        if panel == "heightmap":
            ax = fig.add_subplot(1, len(panels), i + 1)
            im = ax.imshow(gz, origin="lower", extent=(x0, x1, y0, y1), cmap="terrain", interpolation="nearest")
            ax.scatter(spawn[:, 0], spawn[:, 1], marker="x", color="red", label="spawn points")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_aspect("equal")
            ax.legend(loc="upper right", fontsize=8)
            fig.colorbar(im, ax=ax, label="height [m]", shrink=0.8)
        else:
            ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
            stride = max(1, int(np.ceil(max(gz.shape) / 150)))
            sub = (slice(None, None, stride), slice(None, None, stride))
            ax.plot_surface(gx[sub], gy[sub], gz[sub], cmap="terrain", linewidth=0, antialiased=False)
            relief = max(float(gz.max() - gz.min()), 1e-3)
            span = max(x1 - x0, y1 - y0)
            exaggerate = min(10.0, max(1.0, 0.15 * span / relief))
            ax.set_box_aspect((x1 - x0, y1 - y0, relief * exaggerate))
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z [m]")
            title = f"surface (z exaggerated x{exaggerate:.0f})" if exaggerate > 1.0 else "surface"
            ax.set_title(title, fontsize=9)
    fig.savefig(out, dpi=120)
