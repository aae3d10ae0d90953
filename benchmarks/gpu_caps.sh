#!/bin/bash
# Contact culling on the GPU (#4): what TrialSettings.max_geom_pairs (finger-piece pairs, nearest N
# by bounding sphere) and max_plane_pairs (table-piece pairs, lowest N) buy per MJX step, and what
# they cost in label agreement with the C MuJoCo reference at scale. One device call, under 9.5
# minutes. Limits (s): PROFILE_LIMIT (230), LABEL_LIMIT (320).
# Usage (device tool, carry .whl): bash benchmarks/gpu_caps.sh
. benchmarks/device_env.sh
timeout -k 5 ${PROFILE_LIMIT:-230} python benchmarks/profile_mjx_step.py --object cup_000 --batch 8192 --steps 50 \
  --variants label cap8+plane4 cap4+plane2 nocontact --out $OUT/profile_caps_gpu.json 2>&1 | grep -v warp
date +%T
timeout -k 5 ${LABEL_LIMIT:-320} python benchmarks/bench_label.py --batch 8192 --repeats 1 --agree 1000 --categories cup bowl \
  --time-budget $(( ${LABEL_LIMIT:-320} - 60 )) --extra '{"max_geom_pairs": 4, "max_plane_pairs": 2}' --out $OUT 2>&1 | grep -v warp | cut -c1-400
date +%T
