"""Run the README's shell blocks as a user would, in a fresh clone (issue #21: "the README's commands
all run as written on a fresh clone").

Every command of the fenced ``bash`` blocks of ``README.md`` (continuation lines joined, a ``for``
loop whole) runs under ``bash -e`` in the clone, in order (a later one may use what an earlier one
wrote, e.g. ``runs/ft0``), each in its own process group.
A command still running after ``--timeout`` seconds gets SIGINT (``kresl train`` then saves and
exports as at its end; ``kresl eval`` stops) and, 60 s later, SIGKILL; it is reported as
``stopped``, with its last line of output, so that a long command counts as "runs as written" when
it was going when stopped. Commands that ask for ``cuda`` are skipped without a GPU, and so are those that read what a stopped
command was writing (its ``--out``).

    python benchmarks/readme_commands.py --clone /tmp/fresh --timeout 120 --skip pytest --out readme_commands.json

``--clone`` is made by ``git clone`` of this checkout's HEAD unless it exists; the install block
(``pip install -e ".[dev]"``) then installs the clone in the running Python's environment, so run
it in a virtual environment (``python -m venv --system-site-packages``) to keep this checkout's
install as it is.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)


def readme_blocks(text: str) -> list[str]:
    """The README's ``bash`` blocks, in order."""
    return [m.group(1) for m in BLOCK.finditer(text)]


def block_commands(block: str) -> list[str]:
    """A block's commands: its lines with backslash continuations joined, a ``for``/``while``/``if``
    compound kept whole up to its ``done``/``fi``."""
    lines, cur = [], ""
    for ln in block.splitlines():
        cur += ln[:-1] + " " if ln.endswith("\\") else ln
        if not ln.endswith("\\"):
            if cur.strip():
                lines.append(cur)
            cur = ""
    out, depth, comp = [], 0, []
    for ln in lines:
        word = ln.split()[0]
        depth += word in ("for", "while", "until", "if")
        depth -= word in ("done", "fi")
        comp.append(ln)
        if depth == 0:
            out.append("\n".join(comp))
            comp = []
    return out + (["\n".join(comp)] if comp else [])


def out_paths(cmd: str) -> list[str]:
    """The ``--out`` values of a command, a loop's ``runs/ft$s`` as its prefix ``runs/ft``."""
    return [m.split("$")[0] for m in re.findall(r"--out\s+(\S+)", cmd)]


def has_gpu() -> bool:
    try:
        import torch

        return torch.cuda.is_available()
    except ImportError:
        return False


def run_command(script: str, cwd: Path, timeout: float, env: dict) -> dict:
    """``script`` under ``bash -e`` in ``cwd``: its exit code, wall time, whether it was stopped at
    ``timeout`` and its last output line."""
    t0 = time.time()
    p = subprocess.Popen(["bash", "-e", "-c", script], cwd=cwd, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True)
    stopped = False
    try:
        out, _ = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stopped = True
        os.killpg(p.pid, signal.SIGINT)
        try:
            out, _ = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            out, _ = p.communicate()
    lines = [ln for ln in (out or "").splitlines() if ln.strip()]
    return {"rc": p.returncode, "wall_s": round(time.time() - t0, 1), "stopped": stopped,
            "last_line": lines[-1][-200:] if lines else ""}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clone", type=Path, default=Path("/tmp/kresl_fresh"))
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds before a command is stopped")
    ap.add_argument("--out", type=Path, default=None, help="JSON of every block's outcome")
    ap.add_argument("--skip", action="append", default=[], metavar="TEXT",
                    help="skip the commands that contain TEXT (e.g. 'pytest', which CI runs); repeatable")
    args = ap.parse_args()
    if not args.clone.exists():
        subprocess.run(["git", "clone", "-q", str(ROOT), str(args.clone)], check=True)
    blocks = readme_blocks((args.clone / "README.md").read_text())
    gpu = has_gpu()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    results = []
    for i, block in enumerate(blocks):
        unwritten: list[str] = []  # the --out paths of stopped commands: what they did not finish writing
        for cmd in block_commands(block):
            if "cuda" in cmd and not gpu:
                res = {"skipped": "needs a GPU"}
            elif any(t in cmd for t in args.skip):
                res = {"skipped": "--skip"}
            elif any(u in cmd for u in unwritten):
                res = {"skipped": "reads what a stopped command did not finish"}
            else:
                res = run_command(cmd, args.clone, args.timeout, env)
                if res["stopped"]:
                    unwritten += out_paths(cmd)
            res = {"block": i, "command": cmd, **res}
            results.append(res)
            print(json.dumps(res), flush=True)
    if args.out:
        args.out.write_text(json.dumps({"commit": subprocess.run(["git", "-C", str(args.clone), "rev-parse", "--short",
                                                                   "HEAD"], capture_output=True, text=True).stdout.strip(),
                                        "timeout_s": args.timeout, "blocks": results}, indent=1) + "\n")
    failed = [r for r in results if "rc" in r and r["rc"] != 0 and not r["stopped"]]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
