#!/usr/bin/env bash
# Re-split staged GPU wheels (.gpu/part1..N, from the wheel-staging script) into parts that fit one
# device call beside the working tree: a call carries at most 64 MiB in all, tracked tree included,
# so 55 MiB parts do not fit. Keeps install.sh and the checksum in the last part.
#   bash benchmarks/gpu_resplit.sh [PART_MIB]      # default: 62 MiB less the tracked tree
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
tree_mib=$(( ($(git ls-files -z | xargs -0 du -cb | tail -1 | cut -f1) + 1048575) / 1048576 ))
size=${1:-$(( 62 - tree_mib ))}
ls .gpu/part*/wheels.tar.part* >/dev/null 2>&1 || { echo "error: no staged wheels under .gpu/" >&2; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
last=$(ls -d .gpu/part* | sort -V | tail -1)
cp "$last/install.sh" "$last/wheels.sha256" "$tmp/"
for d in $(ls -d .gpu/part* | sort -V); do cat $(ls "$d"/wheels.tar.part* | sort -V); done > "$tmp/wheels.tar"
[ "$(sha256sum "$tmp/wheels.tar" | cut -d' ' -f1)" = "$(cat "$tmp/wheels.sha256")" ] || { echo "error: staged parts do not match their checksum" >&2; exit 2; }
rm -rf .gpu/part*
(cd "$tmp" && split -b "${size}M" -d -a 1 wheels.tar wheels.tar.part)
n=0
for p in "$tmp"/wheels.tar.part*; do n=$((n + 1)); mkdir -p ".gpu/part$n"; mv "$p" ".gpu/part$n/"; done
cp "$tmp/install.sh" "$tmp/wheels.sha256" ".gpu/part$n/"
du -sh .gpu/part* | sed 's/^/  /'
echo "$n parts of at most $size MiB: make $n consecutive run calls."
