#!/bin/bash
# Fetches the wheels the device commands install (benchmarks/device_env.sh) into .whl/ (ignored):
# the set seen to install and run MJX on the GPU machine's Python 3.12, 29 MB. Run here, in the
# repo root. The versions are those every committed GPU figure was measured with; a fresh
# `pip install` here resolves newer ones (see README, "mujoco 4.1.0").
set -euo pipefail
mkdir -p .whl
for pkg in mujoco==4.0.1 mujoco-core==4.0.1 mujoco-studio==4.0.1 mujoco-mjx==3.17.0 trimesh glfw pyopengl; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform any -d .whl "$pkg"
done
ls .whl && du -sh .whl
