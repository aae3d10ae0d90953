"""One pipeline process per workdir: an exclusive ``fcntl.flock`` on ``W/.dggn.lock``.

Two runs in one workdir would write the same renders, shards, checkpoints and results. The lock
file holds the holder's PID, host and command line for the refusal message; the lock itself is the
kernel's, so a killed holder (even SIGKILL) leaves no lock behind, only a file the next run takes
over. Within one process the lock is re-entrant: every ``hold`` of one workdir shares a single open
file, released when the last of them is.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import threading
import time
import weakref
from pathlib import Path

from dggn_jax import layout

_held: dict[str, list] = {}  # real path of a lock file -> [fd, holds], this process's locks
_guard = threading.Lock()


class WorkdirBusy(ValueError):
  """Another process holds the workdir (a ValueError: the command line reports it as an error)."""


class WorkdirHold:
  """One hold of a workdir's lock; ``release`` (idempotent) drops it, as does its owner's collection."""

  def __init__(self, key: str):
    self._key, self._released = key, False

  def release(self) -> None:
    with _guard:
      if self._released:
        return
      self._released = True
      entry = _held.get(self._key)
      if entry is None:
        return
      entry[1] -= 1
      if entry[1] == 0:  # the last hold in this process: the file stays, the lock goes
        del _held[self._key]
        fcntl.flock(entry[0], fcntl.LOCK_UN)
        os.close(entry[0])


def hold(workdir: str | os.PathLike, owner: object | None = None) -> WorkdirHold:
  """Takes (or, held by this process already, shares) the lock of ``workdir``, an existing
  directory; WorkdirBusy names the other process holding it. With ``owner``, the hold is released
  when ``owner`` is garbage-collected, if not before."""
  path = layout.lock_file(workdir)
  key = os.path.realpath(path)
  with _guard:
    if key in _held:
      _held[key][1] += 1
    else:
      _held[key] = [_lock(path), 1]
  out = WorkdirHold(key)
  if owner is not None:
    weakref.finalize(owner, out.release)
  return out


def _lock(path: Path) -> int:
  """An open descriptor of ``path`` holding its exclusive lock, with this process's line in it."""
  try:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
  except OSError as e:
    raise ValueError(f"cannot write into the workdir {path.parent} ({e.strerror}): give a workdir "
                     "this user can write to") from e
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except OSError as e:
    if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
      holder = _read_holder(fd)
      os.close(fd)
      raise WorkdirBusy(_busy_message(path, holder)) from None
    # a file system without flock (some network mounts): run unguarded rather than not at all
    print(f"warning: cannot lock {path} ({e.strerror}); nothing stops a second run in this workdir",
          file=sys.stderr, flush=True)
  line = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%d %H:%M:%S"),
          "command": " ".join(sys.argv)[:500]}
  os.ftruncate(fd, 0)  # over a killed holder's line
  os.pwrite(fd, (json.dumps(line, sort_keys=True) + "\n").encode(), 0)
  return fd


def _read_holder(fd: int) -> dict:
  """The holder's line from the lock file; empty if it has not written it yet (or it is not ours)."""
  try:
    return json.loads(os.pread(fd, 4096, 0).decode() or "{}")
  except (OSError, ValueError):
    return {}


def _busy_message(path: Path, holder: dict) -> str:
  who = f"PID {holder['pid']} on {holder.get('host', '?')}" if "pid" in holder else "another process"
  since = f" since {holder['since']}" if "since" in holder else ""
  command = f" (`{holder['command']}`)" if holder.get("command") else ""
  gone = ""
  if holder.get("host") == socket.gethostname() and "pid" in holder and not _alive(int(holder["pid"])):
    # the lock outlives its writer only in the processes it forked (or a run starting now holds it)
    gone = f"; PID {holder['pid']} has exited, but a process it started still holds the lock (`fuser {path}`)"
  return (f"the workdir {path.parent} is in use by {who}{since}{command}{gone}. Wait for that run to "
          f"finish or stop it (a stopped run resumes where it left off), or use another workdir")


def _alive(pid: int) -> bool:
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:  # alive, another user's
    return True
  return True


def make_workdir(workdir: str | os.PathLike) -> Path:
  """``workdir``, made if absent; a ValueError, before anything is written, where it cannot be one
  (a file, a read-only place)."""
  path = Path(workdir)
  if path.exists() and not path.is_dir():
    raise ValueError(f"the workdir {path} is a file, not a directory: give a new directory or one a "
                     "run made")
  try:
    path.mkdir(parents=True, exist_ok=True)
  except OSError as e:
    raise ValueError(f"cannot make the workdir {path} ({e.strerror}): give a directory this user "
                     "can create") from e
  if not os.access(path, os.W_OK | os.X_OK):
    raise ValueError(f"the workdir {path} is read-only for this user: every stage writes there; make "
                     "it writable or give another workdir")
  return path
