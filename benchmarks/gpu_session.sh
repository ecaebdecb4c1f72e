#!/usr/bin/env bash
# Stages on a GPU machine with Python 3.12 and torch only, after the staged wheels are installed
# (docs/gpu.md): stage the dependencies' wheels into .gpu/partN first, including pydantic,
# pydantic-core, annotated-types and typing-inspection, which Typer needs, and install them into
# /tmp/site. Then:
# Stages (run in this order, one device call each or several per call; every stage leaves small
# files or one tarball in $OUT):
#   bench terrain mpc   flat bench at 4096/16384 envs, every terrain at 4096, MPC collect bench 1/2/15 workers
#   bgcollect           starts (setsid, in the background) the 500-target trot and ext collections, 7 workers each
#   mixbench            bare `kresl bench` on the training ground at the trainbench sizes (TB_SIZES)
#   trainbench          training throughput (sim + PPO) at 16384 and 4096 envs, nothing else running
#   profile             benchmarks/profile_train.py at each TB_SIZES: a training iteration's parts and the PPO
#                       update's operators (rsl-rl's Adam against a fused one)
#   train               `kresl train --preset fast` at 4096 envs for TRAIN_MINUTES (default 3); TRAIN_INIT=POLICY starts
#                       the actor from a policy file (e.g. kresl_warp/pretrained/agent.pt) instead of from scratch
#   trainpair           two `train` runs side by side: /tmp/train4k and /tmp/train4k_b (TRAIN_B_ARGS, TRAIN_B_SEED)
#                       TRAIN_BG=1: in the background, so that a following stage (e.g. eval) shares the machine
#   waitbg              waits for a TRAIN_BG=1 stage of an earlier call and collects its files (bg_*)
#   trainpaper          `kresl train --preset paper` for TRAIN_MINUTES at PAPER_ENVS (default 2048), for the
#                       learning-curve comparison with the fast preset
#   train2gpu           (2-GPU machine) `kresl train --gpus 2` and a 1-GPU run at the same per-GPU env
#                       count (TB_ENVS, default 4096), 2 min each: the multi-GPU scaling factor
#   fits                waits for the collections, starts (background) fit-kernel base/ind/ext on the new data
#   eval                the full protocol: every terrain x controller plus the push sweep, with the new agent
#                       (EVAL_JOBS processes, default 8: on CUDA the kernel and kernel+agent courses share a world,
#                       the MPC has one per course; plus the push sweep's two worlds; EVAL_TIMEOUT s)
#   evalagent           kernel+agent alone on every course and the push sweep, for each policy in EVAL_AGENTS
#                       (EVAL_PARALLEL=1: side by side)
#   evalsmoke           a short four-world check: SMOKE_TERRAINS (default stairs,seesaw) x all controllers, 4 episodes,
#                       --together --jobs 2 (EVAL_TIMEOUT s, default 300)
#   gather              waits for the fits and tars kernels + metrics
#   tests               the CUDA tests
#   terraintests        (in the background) the terrain drop/seesaw/tabletop tests on CUDA; `wait` collects it
#   bash benchmarks/gpu_session.sh STAGE...
set -uo pipefail
export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/warpcache PATH=/tmp/site/bin:$PATH
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
python3 -m pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site . >/dev/null 2>&1 \
  || python3 -m pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site .
kresl() { python3 -m kresl_warp.cli.app "$@"; }
# the actor of every checkpoints/iter_*.pt of run DIR as a slim policy file in DIR/policies (to pick
# among a run's policies on the courses afterwards; 0.2 MB each against 0.9 MB for a checkpoint)
slim_checkpoints() {
  python3 -c "import glob, os, sys; from kresl_warp.train import save_policy; d = sys.argv[1]; os.makedirs(d + '/policies', exist_ok=True); [save_policy(p, d + '/policies/' + os.path.basename(p)) for p in sorted(glob.glob(d + '/checkpoints/iter_*.pt'))]" "$1"
}
log() { echo "== $* ($(date +%T))"; }
for stage in "$@"; do
  case $stage in
    tests)
      log tests
      KRESL_TEST_DEVICES=cuda:0 timeout 420 python3 -m pytest -q -rfE -p no:cacheprovider tests/test_sim.py \
        tests/test_pd.py tests/test_kinematics.py tests/test_gait.py tests/test_command.py tests/test_lpf.py \
        tests/test_kernel_controller.py tests/test_kernel_in_graph.py > "$OUT/cuda_tests.txt" 2>&1
      grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/cuda_tests.txt" | tail -20 ;;
    terraintests)
      log terraintests
      ( KRESL_TEST_DEVICES=cuda:0 timeout 420 python3 -m pytest -q -p no:cacheprovider tests/test_terrain_sim.py \
        > "$OUT/cuda_terrain_tests.txt" 2>&1 ) &
      ;;
    bench)
      log bench
      timeout 400 kresl bench --device cuda:0 --envs 4096 --envs 16384 --seconds 4 --out "$OUT/bench_flat.json" \
        2>&1 | tail -8 | tee "$OUT/bench_flat.txt" ;;
    terrain)
      log terrain
      for t in bumps perlin sinusoidal stairs seesaw tabletop training_mix; do
        timeout 200 kresl bench --device cuda:0 --envs 4096 --seconds 2 --terrain $t --out "$OUT/bench_$t.json" \
          2>&1 | tail -4 | tee -a "$OUT/bench_terrain.txt"
      done ;;
    mpc)
      log mpc
      timeout 300 python3 benchmarks/bench_collect.py --device cuda:0 --envs 128 --workers 1 2 15 --steps 60 \
        --out "$OUT/bench_collect.json" 2>&1 | tail -5 | tee "$OUT/bench_collect.txt" ;;
    collect)
      log collect
      ( time timeout 560 kresl collect --targets 500 --envs 240 --workers 15 --device cuda:0 --out /tmp/trot500 ) \
        2>&1 | tail -5 | tee "$OUT/collect.txt"
      cp /tmp/trot500/dataset.json "$OUT/collect_dataset.json" 2>/dev/null ;;
    bgcollect)
      log bgcollect
      for v in none ext; do
        setsid nohup bash -c "export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/warpcache; start=\$(date +%s); \
          python3 -m kresl_warp.cli.app collect --targets ${COLLECT_TARGETS:-500} --envs ${COLLECT_ENVS:-240} --workers 7 --device ${DEV:-cuda:0} --variations $v \
          --seed 0 --out /tmp/data_$v > /tmp/collect_$v.log 2>&1; echo wall_s \$((\$(date +%s)-start)) >> /tmp/collect_$v.log" \
          > /dev/null 2>&1 < /dev/null &
      done
      sleep 5; nvidia-smi --query-gpu=memory.used --format=csv ;;
    trainbench)
      for n in ${TB_SIZES:-16384 4096}; do
        log train-throughput $n
        timeout -s INT -k 30 ${TB_TIMEOUT:-170} kresl train --kernel kresl_warp/pretrained/kernel_base.pt --envs $n \
          --steps ${TB_STEPS:-6M} --device cuda:0 --seed 0 --push-stride ${PUSH_STRIDE:-5} --out /tmp/tp$n 2>&1 \
          | grep -E "^it|preset|done" | tail -3 | tee "$OUT/train_tp$n.txt"
        cp /tmp/tp$n/metrics.csv "$OUT/train_tp${n}_metrics.csv" 2>/dev/null
      done ;;
    profile)
      for n in ${TB_SIZES:-4096}; do
        log profile $n
        timeout ${PROFILE_TIMEOUT:-240} python3 benchmarks/profile_train.py --device cuda:0 --envs $n \
          --push-stride ${PUSH_STRIDE:-5} --out "$OUT/profile_train_$n.json" 2>&1 | grep -v "^Module" | tail -40
      done ;;
    mixbench)
      # the bare `kresl bench` figure on the training ground at the trainbench sizes, for the ratio
      log mixbench
      timeout 300 kresl bench --device cuda:0 $(for n in ${TB_SIZES:-16384 4096}; do echo --envs $n; done) --seconds 3 \
        --terrain training_mix --out "$OUT/bench_training_mix.json" 2>&1 | tail -8 | tee "$OUT/bench_training_mix.txt" ;;
    train)
      log train
      # SIGINT at the time-out: the trainer saves a checkpoint and exports as at the end
      timeout -s INT -k 40 ${TRAIN_TIMEOUT:-420} kresl train --kernel kresl_warp/pretrained/kernel_base.pt --envs ${TRAIN_ENVS:-4096} \
        --steps 200M --minutes ${TRAIN_MINUTES:-3} ${TRAIN_INIT:+--init "$TRAIN_INIT"} \
        --device cuda:0 --seed 0 --push-stride ${PUSH_STRIDE:-5} --out /tmp/train4k 2>&1 | tee /tmp/train4k.log | grep -E "^it|preset|done" | awk 'NR%10==1' | tail -40 \
        | tee "$OUT/train4k.txt"
      tail -n 15 /tmp/train4k.log > "$OUT/train4k_tail.txt"
      python3 -c "from kresl_warp.train import save_policy; save_policy('/tmp/train4k', '/tmp/train4k/agent.pt')"
      slim_checkpoints /tmp/train4k
      # checkpoint.pt too, so that a later call (a fresh machine) can --resume it
      tar czf "$OUT/train4k.tgz" -C /tmp/train4k agent.pt checkpoint.pt metrics.csv learning_curve.png train.json command.txt \
        policy.onnx policies $(cd /tmp/train4k && ls best_policy.pt 2>/dev/null)
      tail -n 3 /tmp/collect_none.log /tmp/collect_ext.log 2>/dev/null ;;
    trainpair)
      # two fast-preset runs side by side on one GPU (at 4096 envs neither fills it): /tmp/train4k as the
      # `train` stage (plus TRAIN_A_ARGS), and /tmp/train4k_b with the extra options in TRAIN_B_ARGS (e.g. "--set env.push.force=100,350")
      log trainpair
      pair() {
        timeout -s INT -k 40 ${TRAIN_TIMEOUT:-420} kresl train --kernel kresl_warp/pretrained/kernel_base.pt --envs ${TRAIN_ENVS:-4096} \
          --steps 200M --minutes ${TRAIN_MINUTES:-3} ${TRAIN_INIT:+--init "$TRAIN_INIT"} --device cuda:0 --seed $2 \
          --push-stride ${PUSH_STRIDE:-5} --out $1 $3 > $1.log 2>&1
        grep -E "^it|preset|done" $1.log | awk 'NR%10==1' | tail -30 > "$OUT/$(basename $1).txt"
        python3 -c "from kresl_warp.train import save_policy; save_policy('$1', '$1/agent.pt')"
        slim_checkpoints $1
        tar czf "$OUT/$(basename $1).tgz" -C $1 agent.pt checkpoint.pt metrics.csv learning_curve.png train.json command.txt \
          policy.onnx policies $(cd $1 2>/dev/null && ls best_policy.pt 2>/dev/null)
      }
      if [ "${TRAIN_BG:-0}" = 1 ]; then
        # in the background, past this call: its files go to /tmp/bgout, `waitbg` (a later call) collects them
        mkdir -p /tmp/bgout
        ( OUT=/tmp/bgout; pair /tmp/train4k 0 "${TRAIN_A_ARGS:-}" & pair /tmp/train4k_b ${TRAIN_B_SEED:-1} "${TRAIN_B_ARGS:-}" & wait ) \
          > /tmp/bgout.log 2>&1 < /dev/null &
        echo $! > /tmp/bg.pid; disown; sleep 20
      else
        pair /tmp/train4k 0 "${TRAIN_A_ARGS:-}" & pair /tmp/train4k_b ${TRAIN_B_SEED:-1} "${TRAIN_B_ARGS:-}" & wait
        tail -n 4 /tmp/train4k.log /tmp/train4k_b.log
      fi ;;
    waitbg)
      # waits for the background stage started by TRAIN_BG=1 (by its pid: a `pgrep -f` for the stage's
      # name would also match the device call's own command line and wait forever), then collects its files
      log waitbg
      while [ -f /tmp/bg.pid ] && kill -0 "$(cat /tmp/bg.pid)" 2>/dev/null; do sleep 5; done
      for f in /tmp/bgout/*; do [ -e "$f" ] && cp "$f" "$OUT/bg_$(basename "$f")"; done
      tail -n 2 /tmp/train4k.log /tmp/train4k_b.log 2>/dev/null ;;
    trainpaper)
      log trainpaper
      # PAPER_BG=1: in the background, beside a following `train` stage on the same GPU
      paper() {
        timeout -s INT -k 40 ${TRAIN_TIMEOUT:-420} kresl train --kernel kresl_warp/pretrained/kernel_base.pt --preset paper \
          --envs ${PAPER_ENVS:-2048} --steps 200M --minutes ${PAPER_MINUTES:-${TRAIN_MINUTES:-3}} --device cuda:0 --seed 0 \
          --push-stride ${PUSH_STRIDE:-5} --out /tmp/trainpaper 2>&1 | grep -E "^it|preset|done" | awk 'NR%10==1' | tail -30 \
          > "$OUT/trainpaper.txt"
        tar czf "$OUT/trainpaper.tgz" -C /tmp/trainpaper metrics.csv learning_curve.png train.json command.txt
      }
      if [ "${PAPER_BG:-0}" = 1 ]; then paper & sleep 20; else paper; cat "$OUT/trainpaper.txt"; fi ;;
    train2gpu)
      for g in 2 1; do
        log train-gpus $g
        timeout -s INT -k 40 240 kresl train --kernel kresl_warp/pretrained/kernel_base.pt --gpus $g --envs ${TB_ENVS:-4096} \
          --steps 200M --minutes 2 --device cuda:0 --seed 0 --push-stride ${PUSH_STRIDE:-5} --out /tmp/tg$g 2>&1 \
          | grep -E "^it|preset|done" | tail -4 | tee "$OUT/train_gpus$g.txt"
        cp /tmp/tg$g/metrics.csv "$OUT/train_gpus${g}_metrics.csv" 2>/dev/null
      done ;;
    fits)
      # in the background: wait for each collection, then fit on it (base and ind on trot, ext on ext)
      log fits
      for variant in base ind ext; do
        v=none; [ $variant = ext ] && v=ext
        setsid nohup bash -c "export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/warpcache; \
          while ! grep -q wall_s /tmp/collect_$v.log 2>/dev/null; do sleep 5; done; \
          python3 -m kresl_warp.cli.app fit-kernel --variant $variant --data /tmp/data_$v --out /tmp/fit_$variant \
          --epochs ${FIT_EPOCHS:-30} --device ${DEV:-cuda:0} > /tmp/fit_$variant.log 2>&1; echo finished >> /tmp/fit_$variant.log" \
          > /dev/null 2>&1 < /dev/null &
      done
      tail -n 3 /tmp/collect_none.log /tmp/collect_ext.log 2>/dev/null ;;
    eval)
      log eval
      agent=${EVAL_AGENT:-/tmp/train4k/agent.pt}; [ -f $agent ] || agent=kresl_warp/pretrained/agent.pt
      ( time timeout ${EVAL_TIMEOUT:-560} kresl eval --terrain all --pushes --device cuda:0 --agent $agent --workers ${EVAL_WORKERS:-15} --jobs ${EVAL_JOBS:-8} --push-stride ${PUSH_STRIDE:-5} \
        --out /tmp/eval ) 2>&1 | grep -v "^Module" | tail -40 | tee "$OUT/eval.txt"
      tar czf "$OUT/eval.tgz" -C /tmp eval ;;
    evalagent)
      # kernel+agent alone (the MPC and kernel rows do not depend on the agent): the courses and the
      # push sweep for each policy file in EVAL_AGENTS (default: the run's final and best policies);
      # EVAL_PARALLEL=1 runs them side by side on the one GPU (each is mostly CPU-bound bookkeeping)
      evalone() {
        name=$(basename "$(dirname "$1")")_$(basename "$1" .pt)
        log evalagent "$name"
        ( time timeout ${EVAL_TIMEOUT:-260} kresl eval --terrain all --pushes --controller kernel+agent --device cuda:0 \
          --agent "$1" --push-stride ${PUSH_STRIDE:-5} --out /tmp/evalagent_$name ) 2>&1 | grep -v "^Module" | tail -30 \
          > "$OUT/evalagent_$name.txt"
        tar czf "$OUT/evalagent_$name.tgz" -C /tmp evalagent_$name
      }
      for agent in ${EVAL_AGENTS:-/tmp/train4k/agent.pt /tmp/train4k/best_policy.pt}; do
        [ -f "$agent" ] || continue
        if [ "${EVAL_PARALLEL:-0}" = 1 ]; then evalone "$agent" & else evalone "$agent"; fi
      done
      wait
      cat "$OUT"/evalagent_*.txt ;;
    evalsmoke)
      log evalsmoke
      ( time timeout ${EVAL_TIMEOUT:-300} kresl eval --terrain ${SMOKE_TERRAINS:-stairs,seesaw} --controller all --episodes 4 \
        --device cuda:0 --together --jobs 2 --workers ${EVAL_WORKERS:-15} --push-stride ${PUSH_STRIDE:-5} --out /tmp/evalsmoke ) \
        2>&1 | grep -v "^Module" | tail -30 | tee "$OUT/evalsmoke.txt"
      tar czf "$OUT/evalsmoke.tgz" -C /tmp evalsmoke ;;
    gather)
      log gather
      for v in none ext; do
        tail -n 4 /tmp/collect_$v.log | tee -a "$OUT/collect_bg.txt"
        cp /tmp/data_$v/dataset.json "$OUT/dataset_$v.json" 2>/dev/null
      done
      for variant in base ind ext; do
        while ! grep -q finished /tmp/fit_$variant.log 2>/dev/null; do sleep 5; done
        tail -n 3 /tmp/fit_$variant.log
      done
      tar czf "$OUT/fits.tgz" --exclude=tb -C /tmp fit_base fit_ind fit_ext ;;
  esac
done
wait
log done
# at most 8 files come back from a device call: pack this call's small files into one tarball
( cd "$OUT" && files=$(ls | grep -v '\.tgz$') && [ -n "$files" ] && tar czf small.tgz $files && rm -f $files ) || true
