#!/bin/bash
# The MJX-Warp labelling figures of #4 on the GPU machine, in two device calls to one warm machine
# (warp-lang does not fit one call; see benchmarks/device_warp.sh; pack it first with
# benchmarks/pack_warp.sh). The second call must follow the first within the machine's idle
# release (30 s), so have it ready:
#   1. carry [".whl", ".wp/a"]:  bash benchmarks/gpu_warp.sh first   (installs, stashes; then the
#      training, projector and render benchmarks: TRAIN_LIMIT 100 s, PROJECTOR_LIMIT 130 s,
#      RENDER_LIMIT 45 s, 0 skips; TRAIN_ARGS go to bench_train.py)
#   2. carry [".wp/b"]:          bash benchmarks/gpu_warp.sh label   (bench_label --backend warp at
#      batch 8192, 32,768 grasps per object, 400-grasp agreement, then GROUP (1,000) grasps of every
#      object on one group model; LABEL_LIMIT 330 s)
# Writes JSON under $OUT.
case "$1" in
  first)
    mkdir -p /tmp/wp && cp .wp/a/warp.so.xz.00 /tmp/wp/ || exit 1
    . benchmarks/device_env.sh
    [ "${TRAIN_LIMIT:-100}" = 0 ] || timeout -k 5 ${TRAIN_LIMIT:-100} python benchmarks/bench_train.py --mode gpu \
      --time-budget $(( ${TRAIN_LIMIT:-100} - 40 )) ${TRAIN_ARGS} --out $OUT/train_gpu.json 2>&1 | tail -25
    [ "${PROJECTOR_LIMIT:-130}" = 0 ] || timeout -k 5 ${PROJECTOR_LIMIT:-130} python benchmarks/bench_projector.py \
      --mode gpu --out $OUT/projector_gpu.json 2>&1 | tail -30
    [ "${RENDER_LIMIT:-45}" = 0 ] || timeout -k 5 ${RENDER_LIMIT:-45} python benchmarks/bench_render.py --backend mjx \
      --sections 32 128 --scenes 8 --workers 16 --out $OUT/render_gpu.json 2>&1 | tail -10
    date +%T ;;
  label)
    . benchmarks/device_warp.sh
    timeout -k 5 ${LABEL_LIMIT:-330} python benchmarks/bench_label.py --backend warp --batch ${BATCH:-8192} \
      --grasps ${GRASPS:-32768} --repeats 1 --agree 400 --group ${GROUP:-1000} --time-budget $(( ${LABEL_LIMIT:-330} - 110 )) --out $OUT 2>&1 \
      | grep -v "load on device\|iterations limit\|warn_overflow" | cut -c1-700 | tail -25
    date +%T ;;
  *) echo "usage: bash benchmarks/gpu_warp.sh first|label" >&2; exit 2 ;;
esac
