#!/bin/bash
# Packs warp-lang 1.18.0 for the device tool in two pieces under 64 MiB with the .whl wheels
# (see benchmarks/device_warp.sh): .wp/a/warp.so.xz.00 and .wp/b/{warp.so.xz.01,02,warp_py.tar.xz}.
# Run here, in the repo root (needs pip, xz; ~4 min for xz -9e).
set -euo pipefail
grep -q '^/.wp/' .git/info/exclude || echo /.wp/ >> .git/info/exclude
tmp=$(mktemp -d)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --platform manylinux_2_28_x86_64 -d "$tmp" warp-lang==1.18.0
python3 -m pip install -q --no-deps --target "$tmp/site" "$tmp"/warp_lang-*.whl
rm -rf .wp && mkdir -p .wp/a .wp/b
(cd "$tmp/site" && tar --exclude='warp/bin' --exclude='warp/examples' --exclude='warp/tests' --exclude='__pycache__' \
  -cJf "$OLDPWD/.wp/b/warp_py.tar.xz" warp warp_lang-*.dist-info)
xz -9e -T0 -c "$tmp/site/warp/bin/warp.so" | split -b 30000000 -d - .wp/b/warp.so.xz.
mv .wp/b/warp.so.xz.00 .wp/a/
du -b .wp/a .wp/b
