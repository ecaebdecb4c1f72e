#!/usr/bin/env bash
# One device-machine session, after the staged wheels are installed. Typer needs pydantic, which
# stage-wheels does not pack by default: stage with
#   ../shared/gpu/stage-wheels pydantic pydantic-core annotated-types typing-inspection
# then:
# CUDA tests, the flat and terrain benchmarks, the MPC collect benchmark and a 500-target collection.
#   bash benchmarks/gpu_session.sh STAGE...   with STAGE in: tests bench terrain mpc collect
# Everything it writes lands in $OUT (small files only).
set -uo pipefail
export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/warpcache PATH=/tmp/site/bin:$PATH
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
python3 -m pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site . >/dev/null 2>&1 \
  || python3 -m pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site .
kresl() { python3 -m kresl_warp.cli.app "$@"; }
log() { echo "== $* ($(date +%T))"; }
for stage in "$@"; do
  case $stage in
    tests)
      log tests
      KRESL_TEST_DEVICES=cuda:0 timeout 420 python3 -m pytest -q -x -p no:cacheprovider tests/test_sim.py \
        tests/test_pd.py tests/test_kinematics.py tests/test_gait.py tests/test_command.py tests/test_lpf.py \
        2>&1 | tail -6 | tee "$OUT/cuda_tests.txt" ;;
    bench)
      log bench
      timeout 400 kresl bench --device cuda:0 --envs 4096 --envs 16384 --seconds 4 --out "$OUT/bench_flat.json" \
        2>&1 | tail -8 | tee "$OUT/bench_flat.txt" ;;
    terrain)
      log terrain
      for t in bumps perlin sinusoidal stairs seesaw tabletop training_mix; do
        timeout 200 kresl bench --device cuda:0 --envs 4096 --seconds 3 --terrain $t --out "$OUT/bench_$t.json" \
          2>&1 | tail -4 | tee -a "$OUT/bench_terrain.txt"
      done ;;
    mpc)
      log mpc
      timeout 300 python3 benchmarks/bench_collect.py --device cuda:0 --envs 128 --workers 1 2 15 --steps 100 \
        --out "$OUT/bench_collect.json" 2>&1 | tail -5 | tee "$OUT/bench_collect.txt" ;;
    collect)
      log collect
      ( time timeout 560 kresl collect --targets 500 --envs 240 --workers 15 --device cuda:0 --out /tmp/trot500 ) \
        2>&1 | tail -5 | tee "$OUT/collect.txt"
      cp /tmp/trot500/dataset.json "$OUT/collect_dataset.json" 2>/dev/null ;;
  esac
done
log done
