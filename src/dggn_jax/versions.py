"""The installed versions of the packages a run's numbers depend on, and the machine it ran on.

A MuJoCo release moves the renders and the simulated labels, a JAX or Flax release the trained
weights, and so can the processor (XLA's CPU kernels block their sums by the caches and vector
units they find), so a report names all of them: two reports of one recipe agree only where these
agree.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
from pathlib import Path

# The distributions (pip names) whose versions a report states, in the order it lists them.
PACKAGES = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "mujoco", "mujoco-mjx",
            "trimesh")
NOT_INSTALLED = "(not installed)"


def package_version(package: str) -> str:
  """The installed version of distribution ``package``, or ``NOT_INSTALLED``."""
  try:
    return importlib.metadata.version(package)
  except importlib.metadata.PackageNotFoundError:
    return NOT_INSTALLED


def versions() -> dict[str, str]:
  """Python's version and each of ``PACKAGES``'s, by name."""
  return {"python": platform.python_version(), **{p: package_version(p) for p in PACKAGES}}


def versions_line() -> str:
  """``versions()`` as one line for a report: 'Python 3.11.7, jax 0.10.2, ...'."""
  return ", ".join(f"{'Python' if name == 'python' else name} {v}" for name, v in versions().items())


# x86 vector extensions, widest first: ``host_line`` names the widest the processor has.
_VECTOR_FLAGS = ("avx512f", "avx2", "avx", "sse4_2")
CPUINFO = Path("/proc/cpuinfo")


def cpu_summary(cpuinfo: str) -> str:
  """The first processor of a Linux ``/proc/cpuinfo`` text, as 'AMD EPYC (family 25, model 17,
  stepping 1, avx512f)'; '' where the text names no processor."""
  first: dict[str, str] = {}
  for line in cpuinfo.splitlines():
    if not line.strip():
      if first:
        break
      continue
    key, _, value = line.partition(":")
    first.setdefault(key.strip(), value.strip())
  name = first.get("model name") or first.get("Processor") or first.get("cpu model") or ""
  if not name:
    return ""
  ids = [f"{k} {first[f]}" for k, f in (("family", "cpu family"), ("model", "model"),
                                        ("stepping", "stepping")) if first.get(f)]
  flags = set(first.get("flags", "").split())
  ids += [f for f in _VECTOR_FLAGS if f in flags][:1]
  return name + (f" ({', '.join(ids)})" if ids else "")


def host_line() -> str:
  """This machine's processor and CPU count, for a report: 'AMD EPYC (family 25, ...), 2 CPUs,
  x86_64'. The processor comes from /proc/cpuinfo where there is one, else from ``platform``."""
  try:
    cpu = cpu_summary(CPUINFO.read_text(errors="replace"))
  except OSError:
    cpu = ""
  cpu = cpu or platform.processor() or "unknown processor"
  try:
    cpus = len(os.sched_getaffinity(0))  # the CPUs this process may run on
  except (AttributeError, OSError):
    cpus = os.cpu_count() or "?"
  return f"{cpu}, {cpus} CPUs, {platform.machine() or 'unknown architecture'}"
