"""The grasp-label shard schema (version 1). One shard = one scene, one ``.npz`` file.

Per-grasp arrays (N rows, seed-major: all perturbations of seed 0, then seed 1, ...):

=============  ==========  ==================================================================
key            dtype        meaning
=============  ==========  ==================================================================
scene_id       <U (N,)     the scene this grasp belongs to (same for every row of a shard)
seed_index     int32 (N,)  row of ``seeds`` this grasp was perturbed from
action         float32     (N, 6) world-frame grasp: x, y, z (m), intrinsic x-y-z Euler (rad);
                           ``dggn_jax.geometry.action_to_transform`` gives T_world_grasp
label          uint8 (N,)  1 = success (see ``dggn_jax.sim.trial``), 0 = failure
valid          bool (N,)   False: the simulation went non-finite or exploded (label is then 0)
in_collision   bool (N,)   the open gripper started inside the object or table (label is 0)
=============  ==========  ==================================================================

Per-shard arrays:

* ``seeds`` float32 (S, 6): the antipodal seed grasps (stand-ins for the paper's demonstrations).
* ``metadata`` uint8: UTF-8 JSON (sorted keys) with ``schema_version``, ``scene_id``, ``object``
  (``ObjectAsset.metadata()``), ``scene_pose`` (as given) and ``settled_pose`` (the static scene the
  trials started from), ``settings`` (``TrialSettings.to_dict()``), ``gripper``
  (``GripperSpec.to_dict()``), ``job`` (the labelling parameters), ``seed`` (global) and
  ``shard_seed``, ``counts`` (grasps, successes, invalid, in_collision, seeds found) and
  ``dropped_seeds`` (balanced sets: seeds that could not give half successes, see
  ``dggn_jax.sim.seeds.balanced_selection``).

The file name is ``shard_<scene_id>.npz``; identical inputs give byte-identical files.
"""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 1

GRASP_FIELDS = {
    "scene_id": None,  # unicode, checked separately
    "seed_index": np.int32,
    "action": np.float32,
    "label": np.uint8,
    "valid": np.bool_,
    "in_collision": np.bool_,
}
SHARD_FIELDS = ("seeds", "metadata")
META_KEYS = ("schema_version", "scene_id", "object", "scene_pose", "settled_pose", "settings",
             "gripper", "job", "seed", "shard_seed", "counts", "dropped_seeds")


SHARD_GLOB = "shard_*.npz"  # matches every shard_name(...)


def shard_name(scene_id: str) -> str:
  """File name of a scene's shard; scene ids must be safe file-name fragments."""
  sid = str(scene_id)
  if not sid or any(not (c.isalnum() or c in "-_.") for c in sid) or sid.startswith("."):
    raise ValueError(f"scene_id {scene_id!r} must be non-empty letters, digits, '-', '_' or '.'")
  return f"shard_{sid}.npz"


def validate(arrays: dict, meta: dict) -> None:
  """Raise a ValueError unless ``arrays`` and ``meta`` follow schema version 1."""
  missing = [k for k in (*GRASP_FIELDS, *SHARD_FIELDS) if k not in arrays and k != "metadata"]
  if missing:
    raise ValueError(f"shard misses arrays {missing}")
  if meta.get("schema_version") != SCHEMA_VERSION:
    raise ValueError(f"shard schema_version {meta.get('schema_version')} != {SCHEMA_VERSION}")
  absent = [k for k in META_KEYS if k not in meta]
  if absent:
    raise ValueError(f"shard metadata misses {absent}")
  n = len(arrays["label"])
  for key, dtype in GRASP_FIELDS.items():
    a = np.asarray(arrays[key])
    if len(a) != n:
      raise ValueError(f"shard array {key} has {len(a)} rows, label has {n}")
    if dtype is None:
      if a.dtype.kind != "U":
        raise ValueError(f"shard array {key} must be unicode, got {a.dtype}")
    elif a.dtype != dtype:
      raise ValueError(f"shard array {key} must be {np.dtype(dtype)}, got {a.dtype}")
  if np.asarray(arrays["action"]).shape != (n, 6):
    raise ValueError(f"shard action must be (N, 6), got {np.asarray(arrays['action']).shape}")
  seeds = np.asarray(arrays["seeds"])
  if seeds.ndim != 2 or seeds.shape[1] != 6 or seeds.dtype != np.float32:
    raise ValueError(f"shard seeds must be float32 (S, 6), got {seeds.dtype} {seeds.shape}")
  if n and (arrays["seed_index"].min() < 0 or arrays["seed_index"].max() >= len(seeds)):
    raise ValueError("shard seed_index points outside seeds")
  label = np.asarray(arrays["label"])
  if np.any(label > 1) or np.any(label.astype(bool) & ~arrays["valid"]) or np.any(
      label.astype(bool) & arrays["in_collision"]):
    raise ValueError("shard labels must be 0/1 and 0 wherever invalid or in_collision")
