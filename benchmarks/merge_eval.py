"""Merge rows of several ``kresl eval`` outputs into one table, saying where each row came from.

For results that no single run holds: a device call that ran out of time on some (terrain,
controller) pairs, completed from an earlier run of the same weights.

    python benchmarks/merge_eval.py --out DIR RUN/eval.json[:ctrl,ctrl...] ...

Later sources replace earlier ones row by row; ``:ctrl,...`` takes only those controllers (and the
push sweep only if listed without a filter). Writes ``DIR/eval.json`` (``meta.merged_from`` names
each row's source) and ``DIR/eval.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kresl_warp.config import atomic_write_text
from kresl_warp.evaluation import protocol as pr


def _load(spec: str) -> tuple[dict, str]:
    path, _, only = spec.partition(":")
    part = json.loads(Path(path).read_text())
    keep = set(only.split(",")) if only else None
    if keep is not None:
        part["terrains"] = [{**r, "controllers": {c: v for c, v in r["controllers"].items() if c in keep}}
                            for r in part.get("terrains", [])]
        part["push_sweep"] = None
    return part, path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sources", nargs="+", help="eval.json[:controller,...]")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    parts, where = [], {}
    for spec in a.sources:
        part, path = _load(spec)
        parts.append(part)
        dev = part.get("meta", {}).get("device", "?")
        for r in part.get("terrains", []):
            for c in r["controllers"]:
                where[(r["terrain"], c)] = f"{path} ({dev})"
        if part.get("push_sweep"):
            for c in part["push_sweep"]["controllers"]:
                where[("pushes", c)] = f"{path} ({dev})"
    results, sweep = pr.merge_parts(parts)
    order = {n: i for i, n in enumerate(pr.EVAL_TERRAINS)}
    ctrl_order = {"mpc": 0, "kernel": 1, "kernel+agent": 2}
    results.sort(key=lambda r: order.get(r["terrain"], len(order)))
    for r in results:
        r["controllers"] = dict(sorted(r["controllers"].items(), key=lambda kv: ctrl_order.get(kv[0], 9)))
    sources = {f"{t} {c}": s for (t, c), s in sorted(where.items())}
    a.out.mkdir(parents=True, exist_ok=True)
    pr.write_json(a.out / "eval.json", pr.json_ready(results, sweep, {"merged_from": sources}))
    md = ["# kresl eval, merged\n"]
    if results:
        rows = pr.terrain_rows(results)
        md.append(pr.markdown_table(pr.TERRAIN_HEADER + ["source"],
                                    [row + [where[(row[0], row[1])]] for row in rows]))
    if sweep is not None:
        header, rows = pr.push_rows(sweep)
        md.append("\n## Push sweep (success = target reached)\n\n" + pr.markdown_table(header, rows))
        md.append("\n" + "\n".join(f"- {c}: {where[('pushes', c)]}" for c in sweep["controllers"]) + "\n")
    text = "\n".join(md)
    atomic_write_text(a.out / "eval.md", text)
    print(text)


if __name__ == "__main__":
    main()
