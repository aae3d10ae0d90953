"""Object sets: a directory with ``manifest.json`` and ``objects/<name>.npz``.

The manifest is the set's single source of truth: name, seed, generator version, per-category
counts, and one entry per object (name, category, split, relative path, sha256, where it came from,
piece statistics, mass). It is written last and atomically, so a set on disk is always consistent:
an object file without a manifest entry is ignored, never half-listed.

Splits are by object, per category (paper Sec. IV-A: 70 / 10 / 20 % train / val / test, every
category in every split). A category with n objects gets val = max(1, round(0.1 n)), test =
max(1, round(0.2 n)) and the rest train; that needs n >= 3. Below that: n = 2 gives one train and
one test object (no val), n = 1 gives one train object, and the manifest's ``missing_splits`` lists
what is absent. The standard ``vr101`` set has 15 bottles, bowls and cups and 14 plates, mugs,
sugar bowls and teapots (101 objects): 70 train, 10 val, 21 test.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from pathlib import Path

import numpy as np

from dggn_jax.io import TEMP_GLOB, atomic_write_json, read_json
from dggn_jax.objects.asset import CATEGORIES, ObjectAsset, check_category
from dggn_jax.objects.generators import GENERATOR_VERSION, generate_object

MANIFEST = "manifest.json"
FORMAT = "dggn-object-set"
FORMAT_VERSION = 1
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = {"train": 0.7, "val": 0.1, "test": 0.2}
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

VR101_COUNTS = {"bottle": 15, "bowl": 15, "cup": 15, "plate": 14, "mug": 14, "sugarbowl": 14, "teapot": 14}
STANDARD_SETS = {
    # The paper's VR-Grasping-101 stand-in: 101 objects over the 7 categories.
    "vr101": {"per_category": VR101_COUNTS, "seed": 101},
    # Three per category (21 objects, each split non-empty): the quickstart recipe.
    "quickstart": {"per_category": 3, "seed": 0},
}


def sha256_file(path: str | os.PathLike) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as fh:
    for block in iter(lambda: fh.read(1 << 20), b""):
      h.update(block)
  return h.hexdigest()


def check_name(name: str) -> str:
  if not isinstance(name, str) or not NAME_RE.fullmatch(name):
    raise ValueError(f"object name {name!r} must be 1-64 letters, digits, '_', '-' or '.', starting "
                     "with a letter or digit (it becomes a file name)")
  return name


def split_counts(n: int) -> dict[str, int]:
  """Objects per split for a category of ``n`` objects (see the module docstring)."""
  if n < 1:
    raise ValueError(f"a category needs at least one object, got {n}")
  if n == 1:
    return {"train": 1, "val": 0, "test": 0}
  if n == 2:
    return {"train": 1, "val": 0, "test": 1}
  val = max(1, int(np.floor(SPLIT_FRACTIONS["val"] * n + 0.5)))
  test = max(1, int(np.floor(SPLIT_FRACTIONS["test"] * n + 0.5)))
  return {"train": n - val - test, "val": val, "test": test}


@dataclasses.dataclass(frozen=True)
class Entry:
  """One object of a set, as listed in the manifest; ``path`` is absolute."""
  name: str
  category: str
  split: str
  path: Path
  sha256: str
  source: dict
  num_pieces: int
  max_piece_vertices: int
  mass: float

  def to_json(self, root: Path) -> dict:
    return {"name": self.name, "category": self.category, "split": self.split,
            "path": self.path.relative_to(root).as_posix(), "sha256": self.sha256, "source": self.source,
            "num_pieces": self.num_pieces, "max_piece_vertices": self.max_piece_vertices, "mass": self.mass}


def _entry_for(asset: ObjectAsset, split: str, path: Path, source: dict) -> Entry:
  return Entry(name=asset.name, category=asset.category, split=split, path=path, sha256=sha256_file(path),
               source=source, num_pieces=len(asset.pieces),
               max_piece_vertices=max(len(p) for p in asset.pieces), mass=float(asset.mass))


def _counts(entries: list[Entry]) -> dict:
  by_cat = {}
  for e in entries:
    by_cat.setdefault(e.category, {s: 0 for s in SPLITS})[e.split] += 1
  totals = {s: sum(c[s] for c in by_cat.values()) for s in SPLITS}
  return {"total": len(entries), **totals, "by_category": by_cat}


class ObjectSet:
  """A set on disk. ``ObjectSet.load(dir)``; ``entries``; ``names(split, category)``; ``asset(name)``."""

  def __init__(self, root: Path, manifest: dict):
    self.root = Path(root)
    self.manifest = manifest
    self.entries = [Entry(name=o["name"], category=o["category"], split=o["split"], path=self.root / o["path"],
                          sha256=o["sha256"], source=o.get("source", {}), num_pieces=o["num_pieces"],
                          max_piece_vertices=o["max_piece_vertices"], mass=o["mass"])
                    for o in manifest["objects"]]
    self._by_name = {e.name: e for e in self.entries}

  @classmethod
  def load(cls, root: str | os.PathLike) -> "ObjectSet":
    root = Path(root)
    path = root / MANIFEST
    if not path.exists():
      raise FileNotFoundError(f"{root} is not an object set (no {MANIFEST}); create one with "
                              "`dggn objects generate --out DIR`, or of your own meshes with "
                              "`dggn objects import FILE... --set NEW_DIR --category C`")
    manifest = read_json(path)
    if manifest.get("format") != FORMAT:
      raise ValueError(f"{path} is not a dggn object-set manifest (format={manifest.get('format')!r})")
    if manifest.get("format_version", 0) > FORMAT_VERSION:
      raise ValueError(f"{path} has format_version {manifest['format_version']}, newer than this code "
                       f"({FORMAT_VERSION}); update dggn_jax")
    return cls(root, manifest)

  @classmethod
  def create(cls, root: str | os.PathLike, name: str | None = None) -> "ObjectSet":
    """A new, empty set at ``root`` (a directory that does not exist yet, or holds nothing but an
    import cache), for meshes of one's own (``dggn objects import``)."""
    root = Path(root)
    if not can_create(root):
      raise FileExistsError(f"{root} already holds an object set or other files; give a new directory")
    if name is None:
      name = root.name if NAME_RE.fullmatch(root.name) else "imported"
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": check_name(name), "seed": None,
              "generator_version": GENERATOR_VERSION, "per_category": {}, "split_fractions": SPLIT_FRACTIONS}
    manifest = _manifest(header, [], root)
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_json(root / MANIFEST, manifest)
    return cls(root, manifest)

  @property
  def name(self) -> str:
    return self.manifest.get("name", self.root.name)

  def __len__(self) -> int:
    return len(self.entries)

  def entry(self, name: str) -> Entry:
    if name not in self._by_name:
      raise KeyError(f"no object {name!r} in the set at {self.root}; `dggn objects list {self.root}` shows them")
    return self._by_name[name]

  def names(self, split: str | None = None, category: str | None = None) -> list[str]:
    """Object names in manifest order, optionally only one split and/or category."""
    if split is not None and split not in SPLITS:
      raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if category is not None:
      check_category(category)
    return [e.name for e in self.entries
            if (split is None or e.split == split) and (category is None or e.category == category)]

  def empty_splits(self) -> list[str]:
    """The splits (of SPLITS, in order) with no object: the pipeline needs all three."""
    held = {e.split for e in self.entries}
    return [s for s in SPLITS if s not in held]

  def asset(self, name: str, verify: bool = False) -> ObjectAsset:
    """Load one object; with ``verify`` also check its file's sha256 against the manifest."""
    e = self.entry(name)
    if verify and sha256_file(e.path) != e.sha256:
      raise ValueError(f"{e.path} does not match its sha256 in {self.root / MANIFEST}; regenerate the set")
    return ObjectAsset.load(e.path)

  def verify(self) -> list[str]:
    """Names whose file is missing or does not match the manifest's sha256 (empty when all good)."""
    return [e.name for e in self.entries if not e.path.exists() or sha256_file(e.path) != e.sha256]

  def add(self, asset: ObjectAsset, split: str = "test", source: dict | None = None,
          replace: bool = False) -> "ObjectSet":
    """Add ``asset`` (object file first, then the manifest, atomically); returns the updated set."""
    check_name(asset.name)
    if split not in SPLITS:
      raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    check_category(asset.category)
    if asset.name in self._by_name and not replace:
      raise FileExistsError(f"the set at {self.root} already has an object named {asset.name!r}; "
                            "choose another name or pass replace=True (--replace)")
    path = self.root / "objects" / f"{asset.name}.npz"
    existed = path.exists()
    asset.save(path)
    try:
      new = _entry_for(asset, split, path, source or {"kind": "user"})
      entries = [e for e in self.entries if e.name != asset.name] + [new]
      manifest = _manifest(self.manifest, entries, self.root)
      atomic_write_json(self.root / MANIFEST, manifest)
    except BaseException:
      if not existed:
        path.unlink(missing_ok=True)
      raise
    return ObjectSet(self.root, manifest)


def can_create(root: Path) -> bool:
  """Whether ``ObjectSet.create`` may make a set at ``root``: absent, or holding only an import cache."""
  root = Path(root)
  return not root.exists() or (root.is_dir() and all(p.name == "cache" for p in root.iterdir()))


def _manifest(base: dict, entries: list[Entry], root: Path) -> dict:
  m = dict(base)
  m["objects"] = [e.to_json(root) for e in entries]
  m["counts"] = _counts(entries)
  m["missing_splits"] = {c: [s for s in SPLITS if n[s] == 0] for c, n in m["counts"]["by_category"].items()
                         if any(n[s] == 0 for s in SPLITS)}
  return m


def _per_category(per_category) -> dict[str, int]:
  if isinstance(per_category, (int, np.integer)):
    per_category = {c: int(per_category) for c in CATEGORIES}
  if not isinstance(per_category, dict) or not per_category:
    raise ValueError("per_category must be an int or a dict {category: count}")
  unknown = sorted(set(per_category) - set(CATEGORIES))
  if unknown:
    raise ValueError(f"unknown categories {unknown}; choose from {', '.join(CATEGORIES)}")
  out = {c: int(per_category[c]) for c in CATEGORIES if c in per_category and int(per_category[c]) > 0}
  if not out or any(int(v) < 0 for v in per_category.values()):
    raise ValueError(f"per_category needs positive counts, got {per_category}")
  return out


def _refuse_foreign_contents(root: Path) -> None:
  """Raise if ``root`` (which holds no manifest) holds anything but an interrupted generation.

  A set is written as ``objects/*.npz`` and then the manifest, and generating removes the
  ``objects/*.npz`` that the new set does not name, so writing into a directory of the user's other
  files would mix them with the set (or delete .npz files of theirs). A directory that holds only
  ``objects/`` with object files (and a killed writer's temporary files) is a generation that was
  interrupted before its manifest, and is taken over; anything else is refused, even with
  ``overwrite``, which replaces object sets only.
  """
  if not root.exists():
    return
  if not root.is_dir():
    raise FileExistsError(f"{root} is a file, not a directory; choose a new directory for the object set")
  foreign = [p.name for p in root.iterdir() if p.name != "objects"]
  objects = root / "objects"
  if objects.exists():
    if not objects.is_dir():
      foreign.append("objects")
    else:
      foreign += [f"objects/{p.name}" for p in objects.iterdir()
                  if not (p.is_file() and (p.suffix == ".npz" or p.match(TEMP_GLOB)))]
  if foreign:
    shown = ", ".join(sorted(foreign)[:5]) + (", ..." if len(foreign) > 5 else "")
    raise FileExistsError(f"{root} is not empty and holds no object set ({shown}); an object set needs a "
                          "directory of its own: choose a new or empty --out directory")


def generate_set(out_dir: str | os.PathLike, per_category: dict[str, int] | int, seed: int, name: str = "custom",
                 *, overwrite: bool = False, progress: bool = False) -> ObjectSet:
  """Generate a procedural object set into ``out_dir``; deterministic in (per_category, seed).

  Object k of category c is drawn from SeedSequence([seed, index of c, k]), so it does not depend on
  the other counts; the split assignment is a seeded shuffle per category. If ``out_dir`` already
  holds the same set (same seed, counts and generator version, all files intact) it is returned
  as is; a different set there raises FileExistsError unless ``overwrite``. A directory that holds
  other files and no set is refused (``_refuse_foreign_contents``).
  """
  if not isinstance(seed, (int, np.integer)) or seed < 0:
    raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
  counts = _per_category(per_category)
  root = Path(out_dir)
  header = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": check_name(name), "seed": int(seed),
            "generator_version": GENERATOR_VERSION, "per_category": counts, "split_fractions": SPLIT_FRACTIONS}
  if (root / MANIFEST).exists():
    old = ObjectSet.load(root)
    same = all(old.manifest.get(k) == v for k, v in header.items())
    if same and not old.verify():
      return old
    if not overwrite:
      raise FileExistsError(f"{root} already holds a different or damaged object set; use a new --out "
                            "directory or pass overwrite=True (--overwrite)")
  else:
    _refuse_foreign_contents(root)
  plan = []
  for ci, cat in enumerate(CATEGORIES):
    if cat not in counts:
      continue
    n = counts[cat]
    sc = split_counts(n)
    splits = np.array(["train"] * sc["train"] + ["val"] * sc["val"] + ["test"] * sc["test"])
    np.random.default_rng(np.random.SeedSequence([int(seed), ci, 1_000_003])).shuffle(splits)
    plan += [(cat, ci, k, str(splits[k])) for k in range(n)]
  iterator = plan
  if progress:
    from tqdm import tqdm
    iterator = tqdm(plan, desc=f"generating {name}", unit="obj")
  entries = []
  for cat, ci, k, split in iterator:
    obj_name = f"{cat}_{k:03d}"
    asset = generate_object(cat, np.random.SeedSequence([int(seed), ci, k]), obj_name)
    path = asset.save(root / "objects" / f"{obj_name}.npz")
    entries.append(_entry_for(asset, split, path,
                              {"kind": "procedural", "generator_version": GENERATOR_VERSION, "seed": [int(seed), ci, k]}))
  manifest = _manifest(header, entries, root)
  atomic_write_json(root / MANIFEST, manifest)
  keep = {e.path.name for e in entries}
  for stale in [*(root / "objects").glob("*.npz"), *(root / "objects").glob(TEMP_GLOB)]:  # + a killed writer's
    if stale.name not in keep:
      stale.unlink()
  return ObjectSet(root, manifest)


def generate_standard_set(name: str, out_dir: str | os.PathLike, seed: int | None = None, **kw) -> ObjectSet:
  """``generate_set`` with the counts (and default seed) of a standard set: 'vr101' or 'quickstart'."""
  if name not in STANDARD_SETS:
    raise ValueError(f"unknown standard set {name!r}; choose one of {', '.join(STANDARD_SETS)}")
  spec = STANDARD_SETS[name]
  return generate_set(out_dir, spec["per_category"], spec["seed"] if seed is None else seed, name=name, **kw)
