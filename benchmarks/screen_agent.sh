#!/usr/bin/env bash
# Screen a candidate residual agent on CPU before the full protocol (~25 min on 2 cores): the
# protocol's seesaw (16 episodes, the course the agents miss most), then 4 episodes of one harder
# variant of each uneven course (5 cm stairs, 14-degree waves, an 8-degree seesaw).
#   bash benchmarks/screen_agent.sh NAME POLICY [OUT_ROOT]    # one line per run in OUT_ROOT/summary.txt
set -euo pipefail
name=$1 policy=$2 root=${3:-runs/screen}
mkdir -p "$root"
run() {  # label, then kresl eval arguments
  local label=$1; shift
  local out="$root/$name-$label"
  kresl eval --controller kernel+agent --agent "$policy" --out "$out" --force "$@" >"$out.log" 2>&1 || {
    echo "$name $label: kresl eval failed, see $out.log" | tee -a "$root/summary.txt"; return; }
  python3 - "$out/eval.json" "$name $label" <<'PY' | tee -a "$root/summary.txt"
import json, sys
for t in json.load(open(sys.argv[1]))["terrains"]:
    r = t["controllers"]["kernel+agent"]["summary"]
    print(f"{sys.argv[2]}: {t['terrain']} success {r['success'][0]:.3f} of {r['episodes']}, "
          f"targets {r['targets'][0]:.2f}, fall {r['fall'][0]:.2f}")
PY
}
run seesaw --terrain seesaw
run stairs5cm --terrain stairs --episodes 4 --set rise=0.05
run waves14 --terrain sinusoidal --episodes 4 --set max_incline_deg=14
run seesaw8 --terrain seesaw --episodes 4 --set max_tilt_deg=8 --set rest_tilt_deg=8
