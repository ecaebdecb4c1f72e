#!/usr/bin/env bash
# Re-split the staged mjlab peer (.gpu-mjlab/p0..pN, from the peer's staging script) into parts that
# fit one device call beside the working tree (64 MiB in all per call, tracked tree included), as
# gpu_resplit.sh does for our wheels. install.sh, bench.py and the checksum go in the last part;
# install.sh reassembles `part.*` in name order, so the new pieces are named part.00, part.01, ...
#   bash benchmarks/gpu_resplit_mjlab.sh [PART_MIB]      # default: 62 MiB less the tracked tree
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
tree_mib=$(( ($(git ls-files -z | xargs -0 du -cb | tail -1 | cut -f1) + 1048575) / 1048576 ))
size=${1:-$(( 62 - tree_mib ))}
ls .gpu-mjlab/p*/part.* >/dev/null 2>&1 || { echo "error: no staged mjlab parts under .gpu-mjlab/" >&2; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
last=$(ls -d .gpu-mjlab/p* | sort -V | tail -1)
cp "$last/install.sh" "$last/site.sha256" "$last/bench.py" "$tmp/"
for d in $(ls -d .gpu-mjlab/p* | sort -V); do cat $(ls "$d"/part.* | sort -V); done > "$tmp/site.tar.xz"
[ "$(sha256sum "$tmp/site.tar.xz" | cut -d' ' -f1)" = "$(cat "$tmp/site.sha256")" ] || { echo "error: staged parts do not match their checksum" >&2; exit 2; }
rm -rf .gpu-mjlab/p*
(cd "$tmp" && split -b "${size}M" -d -a 2 site.tar.xz part.)
n=0
for p in "$tmp"/part.*; do mkdir -p ".gpu-mjlab/p$n"; mv "$p" ".gpu-mjlab/p$n/"; n=$((n + 1)); done
cp "$tmp/install.sh" "$tmp/site.sha256" "$tmp/bench.py" ".gpu-mjlab/p$((n - 1))/"
du -sh .gpu-mjlab/p* | sed 's/^/  /'
echo "$n parts of at most $size MiB: make $n consecutive run calls (the last runs install.sh)."
