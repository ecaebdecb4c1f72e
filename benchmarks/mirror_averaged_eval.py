"""``kresl eval`` with the residual agent made left-right symmetric at test time.

    python benchmarks/mirror_averaged_eval.py eval --terrain seesaw --controller kernel+agent --jobs 1 --out DIR

Runs the ``kresl`` command line given, with every policy it loads wrapped in
:class:`~kresl_warp.training.symmetry.MirrorAveraged` (``pi(o)`` averaged with the mirror of
``pi`` on the mirrored observation). ``--jobs 1`` keeps the runs in this process, where the wrapper
applies. The probe behind docs/results.md "Left-right symmetry": the shipped agent falls off the
seesaw to its own right in every one of its falls; averaged with its mirror image it crosses no
more often (5 of 16 against 6).
"""

from __future__ import annotations

import sys

import kresl_warp.train as train
from kresl_warp.training.symmetry import MirrorAveraged


def main() -> None:
    args = sys.argv[1:]
    if "--jobs" not in args or args[args.index("--jobs") + 1:][:1] != ["1"]:
        sys.exit("error: pass --jobs 1 (sub-processes would load the plain policy)")
    load = train.load_policy
    train.load_policy = lambda *a, **k: MirrorAveraged(load(*a, **k))
    from kresl_warp.cli.app import app

    sys.argv = ["kresl", *args]
    app()


if __name__ == "__main__":
    main()
