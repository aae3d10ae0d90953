# Sourced by device commands that need MJX's Warp backend (warp-lang 1.18.0, the version mujoco-mjx
# 3.17 pins). Its wheel (149 MB; warp.so 298 MB, 78 MB as xz) is over one device call's 64 MiB, so
# it travels in two calls to one warm machine: the first carries .wp/a (the first 30 MB of
# warp.so.xz) and copies it to /tmp/wp; the second carries .wp/b (the rest, and Warp's Python
# package without its CPU compiler, examples and tests) and sources this file. Built here by
# benchmarks/pack_warp.sh. Exits the calling script if the pieces are not all there.
[ -d /tmp/site/mujoco ] || . benchmarks/device_env.sh
[ -f /tmp/wp/warp.so.xz.00 ] || cp .wp/a/warp.so.xz.00 /tmp/wp/ 2>/dev/null \
  || { echo "device_warp.sh: /tmp/wp/warp.so.xz.00 is missing (the first call of the pair did not run on this machine)"; exit 1; }
if [ ! -f /tmp/site/warp/bin/warp.so ]; then
  tar -xJf .wp/b/warp_py.tar.xz -C /tmp/site && mkdir -p /tmp/site/warp/bin \
    && cat /tmp/wp/warp.so.xz.00 .wp/b/warp.so.xz.01 .wp/b/warp.so.xz.02 | xz -d -T0 > /tmp/site/warp/bin/warp.so \
    || { echo "device_warp.sh: unpacking Warp failed"; exit 1; }
fi
export PYTHONPATH=/tmp/site:$PWD/src PYTHONUNBUFFERED=1
# keep Warp's module-load lines in the benchmark logs (dggn quiets them): they time its kernel compiles
export DGGN_WARP_VERBOSE=${DGGN_WARP_VERBOSE:-1}
python -c "import warp; warp.init()" 2>&1 | tail -4
