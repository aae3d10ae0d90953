"""Frozen config dataclasses from JSON/TOML dicts: unknown keys are errors, lists become tuples."""

from __future__ import annotations

import dataclasses
import tomllib


def from_dict(cls, d: dict, what: str):
  """``cls(**d)`` after rejecting keys ``cls`` lacks (naming them) and turning lists into tuples."""
  known = {f.name for f in dataclasses.fields(cls)}
  unknown = set(d) - known
  if unknown:
    raise ValueError(f"unknown {what} keys {sorted(unknown)}; known: {sorted(known)}")
  return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def toml_value(text: str):
  """A command-line value in TOML syntax (``0.1``, ``[1, 2]``, ``"pallas"``, ``true``); a bare word
  that is not TOML (``pallas``) is that string, and the config it sets says if it is wrong."""
  try:
    return tomllib.loads(f"v = {text.strip()}")["v"]
  except tomllib.TOMLDecodeError:
    return text.strip()
