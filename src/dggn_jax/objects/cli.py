"""``dggn objects``: generate, list, draw and import object sets (the work lives in the library)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dggn_jax.objects.asset import CATEGORIES, category_order


def _generate(args) -> int:
  from dggn_jax.objects.sets import STANDARD_SETS, generate_set

  if args.per_category is not None:
    if args.set is not None:
      raise ValueError("give either --set or --per-category, not both")
    seed = 0 if args.seed is None else args.seed
    s = generate_set(args.out, args.per_category, seed, name=args.name or f"pc{args.per_category}",
                     overwrite=args.overwrite, progress=True)
  else:
    name = args.set or "vr101"
    if name not in STANDARD_SETS:
      raise ValueError(f"unknown --set {name!r}; choose one of {', '.join(STANDARD_SETS)}")
    spec = STANDARD_SETS[name]
    seed = spec["seed"] if args.seed is None else args.seed
    s = generate_set(args.out, spec["per_category"], seed, name=name, overwrite=args.overwrite, progress=True)
  c = s.manifest["counts"]
  print(f"{s.root}: {c['total']} objects (train {c['train']}, val {c['val']}, test {c['test']}), seed {seed}")
  return 0


def _list(args) -> int:
  from dggn_jax.objects.sets import ObjectSet

  s = ObjectSet.load(args.dir)
  rows = [(e.name, e.category, e.split, str(e.num_pieces), str(e.max_piece_vertices), f"{e.mass:.3f}")
          for e in s.entries]
  head = ("name", "category", "split", "pieces", "max_verts", "mass_kg")
  widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
  print("  ".join(h.ljust(w) for h, w in zip(head, widths)))
  for r in rows:
    print("  ".join(v.ljust(w) for v, w in zip(r, widths)))
  c = s.manifest["counts"]
  print(f"# {c['total']} objects: train {c['train']}, val {c['val']}, test {c['test']}")
  return 0


def _sheet(args) -> int:
  from dggn_jax.objects.sets import ObjectSet
  from dggn_jax.objects.sheet import draw_contact_sheet

  s = ObjectSet.load(args.dir)
  names = s.names(split=args.split, category=args.category)
  if not names and (args.split or args.category):
    cats = ", ".join(category_order(e.category for e in s.entries)) or "none"
    raise ValueError(f"no objects of {'category ' + repr(args.category) if args.category else 'any category'}"
                     f"{' in split ' + repr(args.split) if args.split else ''} in {args.dir} "
                     f"(its categories: {cats})")
  out = draw_contact_sheet(s, args.out, cell=args.cell, names=names, same_scale=args.same_scale,
                           show_collision=args.collision)
  print(f"wrote {out} ({len(names)} objects)")
  return 0


def _import(args) -> int:
  from dggn_jax.objects.importer import import_meshes

  names = [args.name] if args.name else None
  if names and len(args.paths) != 1:
    raise ValueError("--name works with a single PATH")
  from dggn_jax.objects.sets import can_create
  new = can_create(Path(args.set))
  s = import_meshes(args.set, args.paths, args.category, split=args.split, scale=args.scale, up=args.up,
                    names=names, mass=args.mass, coacd=args.coacd, replace=args.replace, rest=args.rest)
  if new:
    print(f"created the object set {s.name!r} at {s.root}")
  from dggn_jax.sim.gripper import GripperSpec
  hand = GripperSpec()
  for e in s.entries[-len(args.paths):]:
    print(f"added {e.name}: {e.category}/{e.split}, {e.num_pieces} pieces ({e.source.get('decomposition')}), "
          f"max {e.max_piece_vertices} vertices, {e.mass:.3f} kg")
    friction = s.asset(e.name).friction
    held = hand.max_held_mass(friction)
    if e.mass > held:
      print(f"note: {e.name} weighs {e.mass:g} kg, more than the standard hand can hold (2 pads x "
            f"{hand.finger_force:g} N x friction {max(hand.pad_friction, friction):g} = {held:.1f} kg at most): "
            "every grasp of it will fail unless the hand is stronger (a recipe's [gripper] finger_force, "
            "or dggn label --gripper finger_force=...)")
  missing = s.empty_splits()
  if missing:
    print(f"note: the set has no {' and no '.join(missing)} objects yet; the pipeline trains on the train "
          "split, validates on val and evaluates on test (import more with --split, or into a generated set)")
  return 0


def register(subparsers) -> argparse.ArgumentParser:
  """Add ``objects`` and its sub-subcommands (generate, list, sheet, import) to ``subparsers``."""
  from dggn_jax.objects.importer import MESH_SUFFIXES
  fmt = argparse.RawDescriptionHelpFormatter
  p = subparsers.add_parser(
      "objects", help="generate, import, list and draw object sets", formatter_class=fmt,
      description="Object sets: a directory with manifest.json and objects/<name>.npz. Each object is a "
      "watertight visual mesh plus convex collision pieces (<= 32 vertices each, for MJX), in metres, "
      "z-up, base at z = 0, with mass and friction.",
      epilog="examples:\n  dggn objects generate --set vr101 --out data/objects/vr101\n"
      "  dggn objects generate --per-category 3 --seed 0 --out data/objects/quick\n"
      "  dggn objects list data/objects/vr101\n"
      "  dggn objects sheet data/objects/vr101 --out vr101.png\n"
      "  dggn objects import my_mug.obj --set data/objects/vr101 --category mug --scale 0.001")
  sub = p.add_subparsers(dest="objects_command", metavar="ACTION", required=True)

  g = sub.add_parser("generate", help="generate a procedural set (deterministic from the seed)", formatter_class=fmt,
                     description="Generate procedural objects: bottle, bowl, cup, plate, mug, sugarbowl, teapot. "
                     "--set vr101 gives the paper's 101 objects (15/15/15/14/14/14/14), split 70/10/21 by object "
                     "with every category in every split; --per-category N gives N of each (N >= 3 for "
                     "non-empty splits; N = 2: train + test, N = 1: train only). Re-running with the same "
                     "arguments leaves an intact set as it is.")
  g.add_argument("--set", choices=["vr101", "quickstart"], default=None,
                 help="standard set (default vr101 when --per-category is not given)")
  g.add_argument("--per-category", type=int, default=None, metavar="N", help="N objects of each category")
  g.add_argument("--seed", type=int, default=None, help="seed (default: the standard set's, or 0)")
  g.add_argument("--name", default=None, help="set name recorded in the manifest (with --per-category)")
  g.add_argument("--out", required=True, metavar="DIR",
                 help="output directory: a new or empty one, or one that holds an object set (kept as it is "
                 "if it is the same set)")
  g.add_argument("--overwrite", action="store_true", help="replace a different set already in DIR")
  g.set_defaults(func=_generate)

  ls = sub.add_parser("list", help="table of a set's objects: name, category, split, pieces, max piece "
                      "vertices, mass")
  ls.add_argument("dir", metavar="DIR", help="the object set (a directory with manifest.json)")
  ls.set_defaults(func=_list)

  sh = sub.add_parser("sheet", help="draw a PNG contact sheet of a set (software renderer, no OpenGL)")
  sh.add_argument("dir", metavar="DIR", help="the object set (a directory with manifest.json)")
  sh.add_argument("--out", required=True, metavar="PNG", help="the PNG file to write")
  sh.add_argument("--cell", type=int, default=160, help="pixels per object (default 160)")
  sh.add_argument("--split", choices=["train", "val", "test"], default=None, help="only this split")
  sh.add_argument("--category", default=None, help="only this category")
  sh.add_argument("--same-scale", action="store_true", help="one scale for all objects (true relative sizes)")
  sh.add_argument("--collision", action="store_true", help="draw the convex collision pieces instead")
  sh.set_defaults(func=_sheet)

  im = sub.add_parser("import", help="add OBJ/STL/PLY/GLB meshes to a set", formatter_class=fmt,
                      description="Import mesh files (read with trimesh; scenes are merged). Coordinates are "
                      "taken as metres: a mesh over 2 m across is refused as probably millimetres unless you "
                      "pass --scale. The mesh is repaired (merged vertices, fixed winding, small holes filled), "
                      "must then be watertight, is re-centred on the z axis with its base at z = 0, and gets "
                      "convex collision pieces: its hull if nearly convex, else a voxel split (or CoACD with "
                      "--coacd). Dropped on the table, as every scene stands its object, it must come to "
                      "rest upright (see --rest). It takes the file's main colour, else its category's. "
                      "A bad file leaves the set unchanged; a new directory becomes a new set.")
  im.add_argument("paths", nargs="+", metavar="PATH",
                  help=f"mesh files ({', '.join(MESH_SUFFIXES)}); each becomes one object")
  im.add_argument("--set", required=True, metavar="DIR",
                  help="the object set to add to; a directory that does not exist yet becomes a new set")
  im.add_argument("--category", required=True,
                  help=f"one of the generated categories ({', '.join(CATEGORIES)}) or your own name, "
                       "e.g. drill (1-32 lower-case letters, digits, '_'); tables group by it")
  im.add_argument("--split", choices=["train", "val", "test"], default="test", help="default test")
  im.add_argument("--scale", type=float, default=None, help="multiply coordinates (0.001 for mm, 0.01 for cm)")
  im.add_argument("--up", choices=["z", "y"], default="z", help="the file's up axis (default z)")
  im.add_argument("--rest", choices=["base", "stable"], default="base",
                  help="base: the object stands as the file has it (after --up); stable: turn it onto its "
                       "most probable stable face (for a mesh exported lying or tilted). Either way it must "
                       "come to rest upright when dropped on the table, or the import is refused")
  im.add_argument("--name", default=None, help="object name (single PATH; default: file name)")
  im.add_argument("--mass", type=float, default=None, help="kg (default: the category's density x volume, clipped; a category of your own: 600 kg/m^3, 0.1-0.6 kg)")
  im.add_argument("--coacd", action="store_true", help="decompose with CoACD (pip install 'dggn_jax[coacd]')")
  im.add_argument("--replace", action="store_true", help="replace an object of the same name")
  im.set_defaults(func=_import)
  return p
