"""Where an MJX trial step spends its time: physics steps/s of one vr101 object under variants.

A batch of ``--batch`` copies of the object's trial scene (gripper lowered onto it, fingers
closing) steps ``--steps`` times in one jitted scan, per variant:

* ``label``: the labelling settings (merged collisions, 10 solver / 10 line-search iterations)
* ``unmerged``: MJX's own collision driver
* ``iter1``: 1 solver and 1 line-search iteration (what the solver costs)
* ``capN``: box-mesh pairs cut to the N nearest (what narrow-phase collision costs)
* ``planeN``: table-piece pairs cut to the N lowest (``TrialSettings.max_plane_pairs``)
* variants combine with ``+``, e.g. ``cap8+plane4``
* ``nocontact``: contacts disabled (what everything but contacts costs)

    python benchmarks/profile_mjx_step.py --object cup_000 --batch 8192 --steps 50
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

VARIANTS = ("label", "unmerged", "iter1", "cap12", "nocontact")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--object", default="cup_000", help="vr101 object name")
  p.add_argument("--batch", type=int, default=8192)
  p.add_argument("--steps", type=int, default=50)
  p.add_argument("--variants", nargs="+", default=list(VARIANTS))
  p.add_argument("--out", type=Path)
  args = p.parse_args(argv)
  from dggn_jax.mjx_import import mjx
  from dggn_jax.objects.sets import generate_standard_set
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.collide import merged_collisions, rounded_hulls
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.settings import LABEL_SETTINGS
  from dggn_jax.sim.trial import _put_model
  asset = generate_standard_set("vr101", Path(tempfile.mkdtemp()) / "objects").asset(args.object)
  pose = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  top = float(np.max(np.concatenate(asset.pieces)[:, 2]))
  rows = []
  print(f"{jax.devices()[0].device_kind}: {args.object} ({len(asset.pieces)} pieces), batch {args.batch}, "
        f"{args.steps} steps", flush=True)
  for v in args.variants:
    parts = set(v.split("+"))
    num = lambda prefix: next((int(t[len(prefix):]) for t in parts if t.startswith(prefix)), -1)
    settings = dataclasses.replace(LABEL_SETTINGS, piece_bins=(13, 19, 25, 33),
                                   max_geom_pairs=num("cap"), max_plane_pairs=num("plane"))
    if "iter1" in parts:
      settings = dataclasses.replace(settings, iterations=1, ls_iterations=1)
    tm = build_trial_model(asset, pose, settings=settings)
    mjm = tm.mj_model
    if "nocontact" in parts:
      mjm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    merged = "unmerged" not in parts
    ctx = merged_collisions if merged else contextlib.nullcontext
    m = rounded_hulls(_put_model(mjm)) if merged else _put_model(mjm)
    with ctx():
      d = mjx.make_data(m)
    qpos = np.array(mjm.qpos0)
    qpos[tm.gripper_qposadr:tm.gripper_qposadr + 3] = (0.0, 0.0, top + 0.03)
    d = d.replace(qpos=jnp.asarray(qpos), ctrl=jnp.full_like(d.ctrl, tm.gripper.finger_travel),
                  mocap_pos=jnp.asarray(qpos[tm.gripper_qposadr:tm.gripper_qposadr + 3])[None])
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (args.batch,) + x.shape), d)

    def run(b, m=m, ctx=ctx):
      with ctx():
        step = jax.vmap(lambda x: mjx.step(m, x))
        return jax.lax.scan(lambda c, _: (step(c), None), b, None, length=args.steps)[0]

    fn = jax.jit(run)
    t = time.perf_counter()
    jax.block_until_ready(fn(batch))
    first = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(fn(batch))
    steady = time.perf_counter() - t
    row = {"variant": v, "ncon": int(d._impl.ncon), "first_call_s": round(first, 2),
           "steady_s": round(steady, 4), "steps_per_s": round(args.batch * args.steps / steady),
           "ms_per_step": round(1e3 * steady / args.steps, 3)}
    rows.append(row)
    print(json.dumps(row), flush=True)
  if args.out:
    from dggn_jax.io import atomic_write_json
    atomic_write_json(args.out, {"device": jax.devices()[0].device_kind, "object": args.object,
                                 "pieces": len(asset.pieces), "batch": args.batch, "steps": args.steps,
                                 "results": rows})
  return 0


if __name__ == "__main__":
  sys.exit(main())
