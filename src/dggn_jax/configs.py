"""Frozen config dataclasses from JSON/TOML dicts: unknown keys are errors, lists become tuples."""

from __future__ import annotations

import dataclasses
import functools
import tomllib
import types
import typing

import numpy as np


def from_dict(cls, d: dict, what: str):
  """``cls(**d)`` after rejecting keys ``cls`` lacks (naming them) and turning lists into tuples."""
  known = {f.name for f in dataclasses.fields(cls)}
  unknown = set(d) - known
  if unknown:
    raise ValueError(f"unknown {what} keys {sorted(unknown)}; known: {sorted(known)}")
  hints = _hints(cls)
  for k, v in d.items():
    expected = _expected(hints.get(k), v)
    if expected:
      raise ValueError(f"{what} {k}: expected {expected}, got {v!r}")
  try:
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
  except ValueError as e:  # the class's own checks name the field; say which table it is in
    if str(e).startswith(what):
      raise
    raise ValueError(f"{what}: {e}") from None


@functools.cache
def _hints(cls) -> dict:
  return typing.get_type_hints(cls)


# The scalar types a value is checked against, and what the message calls them. An int passes for
# a float (TOML's `10` for 10.0), NumPy scalars for their kinds (code passes array elements); a
# bool is neither int nor float (it is an int subclass in Python).
_SCALARS = {int: ("an integer", (int, np.integer)), float: ("a number", (int, float, np.integer, np.floating)),
            bool: ("true or false", (bool, np.bool_)),
            str: ("a string", (str,)), tuple: ("a list", (list, tuple))}


def _expected(hint, value) -> str | None:
  """What ``hint`` wants if ``value`` is not of it (None if it is, or the hint is not checked here)."""
  options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)
  wants = []
  for option in options:
    if option is type(None):
      if value is None:
        return None
      wants.append("nothing (leave it out)")
      continue
    option = typing.get_origin(option) or option
    if option not in _SCALARS:
      return None  # a nested config, a dict: its own from_dict checks it
    name, accepted = _SCALARS[option]
    if isinstance(value, accepted) and (option is bool or not isinstance(value, (bool, np.bool_))):
      return None
    wants.append(name)
  return " or ".join(wants) if wants else None


def toml_value(text: str):
  """A command-line value in TOML syntax (``0.1``, ``[1, 2]``, ``"pallas"``, ``true``); a bare word
  that is not TOML (``pallas``) is that string, and the config it sets says if it is wrong."""
  try:
    return tomllib.loads(f"v = {text.strip()}")["v"]
  except tomllib.TOMLDecodeError:
    return text.strip()
