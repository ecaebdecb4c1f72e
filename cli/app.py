"""The ``kresl`` Typer app. Each command lives in its own module under ``cli/``."""

from __future__ import annotations

import typer

from kresl_warp.cli import average as _average
from kresl_warp.cli import bench as _bench
from kresl_warp.cli import collect as _collect
from kresl_warp.cli import evaluate as _eval
from kresl_warp.cli import fit_kernel as _fit_kernel
from kresl_warp.cli import train as _train
from kresl_warp.cli.analyze import analyze_app
from kresl_warp.cli.common import guard_app
from kresl_warp.cli.terrain import terrain_app

app = typer.Typer(
    name="kresl",
    help="Quadruped locomotion by kernel-based residual learning on NVIDIA Warp and Newton.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def version() -> str:
    """The installed package's version, or the source tree's when it is not installed."""
    from importlib import metadata

    try:
        return metadata.version("kresl")
    except metadata.PackageNotFoundError:
        from kresl_warp import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"kresl {version()}")
        raise typer.Exit()


@app.callback()
def _root(
    show_version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                      help="Print the version and exit."),
) -> None:
    """kresl: collect (MPC expert) -> fit-kernel -> train (PPO residual) -> eval."""


app.command("collect")(_collect.collect)
app.command("fit-kernel")(_fit_kernel.fit_kernel)
app.command("train")(_train.train)
app.command("bench")(_bench.bench)
app.command("eval")(_eval.eval_cmd)
app.command("average")(_average.average)
app.add_typer(terrain_app, name="terrain")
app.add_typer(analyze_app, name="analyze")
guard_app(app)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
