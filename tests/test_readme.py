"""The README's shell blocks as ``benchmarks/readme_commands.py`` splits them into commands."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("readme_commands", ROOT / "benchmarks" / "readme_commands.py")
rc = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rc)


def test_block_commands_join_continuations_and_keep_loops_whole():
    block = ("kresl train --a 1 \\\n    --b 2\n"
             "for s in 0 1; do\n  kresl train --seed $s \\\n      --out runs/ft$s\ndone\n"
             "\nkresl average runs/ft0 runs/ft1 --out x.pt   # a comment\n")
    cmds = rc.block_commands(block)
    assert len(cmds) == 3
    assert cmds[0].split() == ["kresl", "train", "--a", "1", "--b", "2"]
    assert cmds[1].startswith("for s in 0 1; do") and cmds[1].rstrip().endswith("done")
    assert "--out runs/ft$s" in cmds[1]
    assert cmds[2].startswith("kresl average")


def test_readme_blocks_hold_the_three_user_commands():
    """Set up and test, the main job, a GPU training run: the README's first three blocks."""
    blocks = rc.readme_blocks((ROOT / "README.md").read_text())
    cmds = [c for b in blocks[:3] for c in rc.block_commands(b)]
    assert cmds[0].startswith("pip install -e") and cmds[1] == "pytest"
    assert cmds[2] == "kresl eval --terrain stairs"
    assert any(c.startswith("kresl train") and "cuda" in c for c in cmds[3:])


def test_out_paths_of_a_command_and_of_a_loop():
    assert rc.out_paths("kresl train --kernel k.pt --out runs/g995 --set a=1") == ["runs/g995"]
    assert rc.out_paths("for s in 0 1; do\n  kresl train --out runs/ft$s\ndone") == ["runs/ft"]
    assert rc.out_paths("kresl eval --terrain stairs") == []
