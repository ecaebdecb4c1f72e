#!/usr/bin/env bash
# One device-machine session: install the staged wheels, run the device-parameterised tests on
# CUDA, then the benchmarks. Results land in $OUT (see ../shared/gpu/stage-wheels for the parts).
#   usage (last part's call): bash benchmarks/gpu_session.sh [tests|bench|terrain|all]...
set -uo pipefail
export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/warpcache PATH=/tmp/site/bin:$PATH
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
python3 -m pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site . >/dev/null 2>&1 \
  || python3 -m pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site .
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
what=${*:-all}
for w in $what; do
  case $w in
    tests|all)
      KRESL_TEST_DEVICES=cuda:0 timeout 900 python3 -m pytest -q -x tests/test_sim.py tests/test_pd.py \
        tests/test_kinematics.py tests/test_gait.py tests/test_command.py tests/test_lpf.py 2>&1 | tail -25 | tee "$OUT/cuda_tests.txt" ;;&
    bench|all)
      timeout 900 python3 -m kresl_warp.cli.app bench --device cuda:0 --envs 4096 --envs 16384 --seconds 5 \
        --out "$OUT/bench_flat.json" 2>&1 | tail -12 | tee "$OUT/bench_flat.txt" ;;&
    *) ;;
  esac
done
