#!/bin/bash
# The paper-scale recipe (data_gen/vr_grasping_101.toml) in one device call (#6/#7): full data
# (101 objects, 202 scenes x 32 views, ~160K grasps to simulate, balanced test sets), training capped
# by wall-clock budgets so the run fits one 10-minute command. The defaults are the evaluation
# settings of experiments/results/vr101_h200 (C MuJoCo labels on the host's cores, 2 azimuths,
# 4 planning repeats), so one call's tables compare with that longer three-call run; the shape
# network trains beside the labelling (--overlap auto: C labels + a GPU), and with any labels the
# outcome stages', evaluate's and plan's programs compile beside its training. Extra arguments are
# passed to `dggn reproduce` after the defaults (e.g. --set plan.repeats=8 --set shape.time_budget_s=200;
# with Warp labels, --set 'plan.backend="mujoco"' checks the planners' poses on the CPU cores instead;
# --overlap on is refused with Warp labels, whose CUDA-graph captures fail training launched beside them).
# Resumable: a second call on the still-warm machine continues the workdir runs/vr101.
# Returns $OUT/vr101.tgz (report, figures, stages.json, training logs) and $OUT/vr101_log.txt.
# If the limit (LIMIT, default 540 s; the wheels install first, ~20 s) cuts the run short, the report stage runs alone on what exists.
# Usage (device tool, carry .whl): bash benchmarks/gpu_vr101.sh [--set K=V ...]
# With MJX-Warp labels (LABEL_BACKEND=warp; warp-lang travels in two calls to one warm machine, see
# benchmarks/device_warp.sh): first carry [".whl", ".wp/a"] and run
# `TRAIN_LIMIT=0 PROJECTOR_LIMIT=0 RENDER_LIMIT=0 bash benchmarks/gpu_warp.sh first` (installs and
# stashes, ~25 s), then within 30 s carry [".wp/b"] and run `LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh`.
# BARE=1 first removes the workdir and every compile cache the machine may hold (JAX's, Warp's
# kernels, the CUDA driver's JIT cache), so that the run costs what it costs on a bare machine.
[ "${BARE:-0}" = 1 ] && rm -rf runs/vr101 ~/.cache/warp ~/.cache/jax ~/.cache/dggn_jax ~/.nv
B=${LABEL_BACKEND:-mujoco}
case "$B" in
  mujoco) . benchmarks/device_env.sh ;;
  warp) . benchmarks/device_warp.sh ;;
  *) echo "LABEL_BACKEND must be mujoco or warp, got $B" >&2; exit 2 ;;
esac
W=runs/vr101
DEFAULTS=(--set 'model.projector_impl="pallas"' --set "label.job.backend=\"$B\""
          --set "eval_label.job.backend=\"$B\"" --set shape.time_budget_s=120
          --set outcome.time_budget_s=50 --set baseline.time_budget_s=45 --set evaluate.batch=2048
          --set evaluate.azimuths=2 --set plan.repeats=4)
timeout -k 10 ${LIMIT:-540} python -m dggn_jax.cli reproduce --recipe data_gen/vr_grasping_101.toml --workdir $W \
  "${DEFAULTS[@]}" "$@" 2>&1 \
  | tr '\r' '\n' | tee $OUT/vr101_log.txt | grep --line-buffered -v "%|\|warp\|^\s*$" | cut -c1-300
rc=${PIPESTATUS[0]}; echo "rc=$rc"; date +%T
if [ "$rc" != 0 ]; then  # cut short (or failed): report what exists (the same recipe: the workdir's)
  timeout -k 5 ${REPORT_LIMIT:-25} python -m dggn_jax.cli reproduce --recipe data_gen/vr_grasping_101.toml --workdir $W \
    --stages report --no-progress "${DEFAULTS[@]}" "$@" 2>&1 | grep -v warp | tail -5
fi
cat $W/stages.json 2>/dev/null
tar czf $OUT/vr101.tgz -C $W $(cd $W && ls -d report stages.json train/*/metrics.jsonl recipe.json results/*.json 2>/dev/null)
