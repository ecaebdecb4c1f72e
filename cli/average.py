"""``kresl average``: one policy from the weighted average of fine-tunes of one policy (a model soup)."""

from __future__ import annotations

from pathlib import Path

import typer

from kresl_warp import checks


def average(
    policies: list[Path] = typer.Argument(..., help="Two or more policies of one actor config: `kresl train` "
                                          "run dirs, checkpoints or policy files (e.g. fine-tunes of one agent)"),
    out: Path = typer.Option(..., "--out", help="The averaged policy file to write (a kresl policy file)"),
    weights: str = typer.Option(None, "--weights", help="Comma-separated weights, one per policy "
                                "(default equal; normalised to sum to 1)"),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file"),
) -> None:
    """Average the actors of several policies (weights, action std and observation statistics) into
    one policy file that `kresl eval --agent` and `kresl train --init` read."""
    from kresl_warp.errors import BadInput
    from kresl_warp.training.policy import average_policies

    checks.out_file(out, force)
    w = None
    if weights is not None:
        try:
            w = [float(x) for x in weights.split(",")]
        except ValueError:
            raise BadInput(f"--weights must be comma-separated numbers, got {weights!r}") from None
    dst = average_policies(policies, out, w, meta={"command": "kresl average " + " ".join(map(str, policies))
                                                   + (f" --weights {weights}" if weights else "")})
    typer.echo(f"wrote {dst} (the average of {len(policies)} policies)")
