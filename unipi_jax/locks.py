"""One writer per directory: an advisory lock file holding the writer's pid.

  with locks.DirLock(workdir, "training run"):
    ...                                  # only one process writes workdir here

The lock is `DIR/.lock`, held with `fcntl.flock` (the kernel drops it when the
holder dies, even by kill -9) and holding the holder's pid and host. A second
live writer gets `LockHeldError` naming that pid. A lock file still naming a
pid after its holder died is stale: the next writer takes it over and says so
on stderr. Release removes the file while still holding it; a writer that
opened the removed file notices (another inode under the name) and retries,
so two writers never hold two files of the same name.
"""
import fcntl
import json
import os
import socket
import sys
import time

LOCK_FILE = ".lock"


class LockHeldError(RuntimeError):
  """Another live process holds the directory's lock."""


def pid_alive(pid):
  """True when a process with this pid exists on this host."""
  try:
    os.kill(int(pid), 0)
  except ProcessLookupError:
    return False
  except PermissionError:
    return True
  return True


def _read(f):
  f.seek(0)
  text = f.read()
  try:
    return json.loads(text) if text.strip() else None
  except json.JSONDecodeError:
    return {"unreadable": text[:80]}


class DirLock:
  """The lock of `directory` (created if missing); a context manager.

  Attributes:
    path: the lock file.
    took_over: the stale holder's record ({"pid", "host", "since"}) or None.
  """

  def __init__(self, directory, what="directory"):
    self.directory, self.what = directory, what
    self.path = os.path.join(directory, LOCK_FILE)
    self._f, self.took_over = None, None

  def acquire(self):
    os.makedirs(self.directory, exist_ok=True)
    while True:
      f = open(self.path, "a+")
      try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
      except BlockingIOError:
        holder = _read(f) or {}
        f.close()
        raise LockHeldError(
            f"{self.what} {self.directory} is locked by pid {holder.get('pid', '?')} on "
            f"{holder.get('host', '?')} (since {holder.get('since', '?')}); wait for it to "
            f"finish or stop it (its lock file: {self.path})") from None
      try:
        same = os.stat(self.path).st_ino == os.fstat(f.fileno()).st_ino
      except FileNotFoundError:
        same = False
      if same:
        break
      f.close()          # the holder released (removed) it between our open and flock: retry
    old = _read(f)
    if old:
      self.took_over = old
      alive = "not running" if not pid_alive(old.get("pid", -1)) else "no longer holding it"
      print(f"[lock] {self.path}: taking over a stale lock of pid {old.get('pid', '?')} "
            f"({alive}; it was stopped without releasing it)", file=sys.stderr, flush=True)
    f.seek(0)
    f.truncate()
    f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                        "since": time.strftime("%Y-%m-%dT%H:%M:%S")}))
    f.flush()
    self._f = f
    return self

  def release(self):
    if self._f is None:
      return
    try:
      os.unlink(self.path)         # while still locked; a waiter that opened it retries
    except FileNotFoundError:
      pass
    finally:
      fcntl.flock(self._f.fileno(), fcntl.LOCK_UN)
      self._f.close()
      self._f = None

  def __enter__(self):
    return self.acquire()

  def __exit__(self, *exc):
    self.release()
    return False
