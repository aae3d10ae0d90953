"""The installed versions of the packages a run's numbers depend on.

A MuJoCo release moves the renders and the simulated labels, a JAX or Flax release the trained
weights, so a report names them: two reports of one recipe agree only where these agree.
"""

from __future__ import annotations

import importlib.metadata
import platform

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
