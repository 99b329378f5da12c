"""Claims on tasks, so that each is run by one run at a time: files with a heartbeat
(:class:`_Claims`), and the claim methods of a store (:class:`_ClaimsOfARun`)."""
import contextlib
import fcntl
import json
import os
import socket
import threading
import time
import uuid
from pathlib import Path

from .errors import _writing

CLAIM_STALE_AFTER = 120.0   # seconds without a heartbeat after which a claim is stale
_HOST = socket.gethostname()


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:     # alive, someone else's
        return True
    except (OverflowError, ValueError):
        return False
    return True


class _Claims:
    """Claims on tasks, so that each is run by one run at a time.

    A claim is a file ``<folder>/<task id>`` created with ``O_CREAT | O_EXCL``
    (atomic: one creator wins), holding the owner's pid, host, time and a
    token naming the run.  The owner refreshes the files' modification time (a
    heartbeat every ``stale_after / 4`` seconds, from a thread) while it holds
    them, and removes them when the task's record is written.  A claim is
    stale, and taken over, when its owner is a process of this host that no
    longer exists, when its heartbeat is older than ``stale_after`` (a
    process on another host, or a reused pid), or when it is unreadable.
    Taking over and releasing happen under an exclusive ``flock`` of
    ``<folder>/.lock``, so two runs never both take over one stale claim, and a
    run never removes a claim that is no longer its own.

    :meth:`close` removes every claim file of this run, even one whose
    :meth:`acquire` or :meth:`release` an interrupt (Ctrl-C) cut short: a
    name is noted before its file is made (a file made but not yet written
    is unreadable, and removed as stale), and forgotten only once its file
    is gone.
    """

    def __init__(self, folder, stale_after=CLAIM_STALE_AFTER):
        self.folder = Path(folder)
        self.stale_after = float(stale_after)
        self.token = uuid.uuid4().hex
        self._held = set()
        self._claiming = None   # the name being acquired: its file may exist, not yet held
        self._stop = threading.Event()
        self._heartbeat = None

    @contextlib.contextmanager
    def _locked(self):
        with _writing(self.folder / ".lock"):   # a store that cannot be written: name it
            self.folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def acquire(self, name):
        """Claim ``name``; False if a live other run holds it."""
        self._claiming = name          # before its file is made: close() releases it
        if not self._take(self.folder / name):
            self._claiming = None
            return False
        self._held.add(name)
        self._claiming = None
        if self._heartbeat is None:
            # a stop of its own: a heartbeat whose start() a Ctrl-C cut short ends at close()
            self._stop = threading.Event()
            self._heartbeat = threading.Thread(target=self._beat, args=(self._stop,),
                                               daemon=True, name="ase-granular claims heartbeat")
            self._heartbeat.start()
        return True

    def _take(self, path):
        """Make the claim file ``path``, or take it over if it is stale; whether it is this
        run's now."""
        with self._locked():
            if self._create(path):
                return True
            owner = self._owner(path)
            if owner is not None and owner.get("token") == self.token:
                return True
            if not self._is_stale(path, owner):
                return False
            path.unlink(missing_ok=True)
            return self._create(path)

    def release(self, name):
        """Give up the claim on ``name`` (if it is still this run's)."""
        self._remove(name)
        self._held.discard(name)       # once its file is gone: close() finishes a release cut short

    def close(self):
        """Release every claim still held, and one whose acquire was cut short, and stop the
        heartbeat."""
        for name in list(self._held):
            self.release(name)
        if self._claiming is not None:   # its file may be this run's, or made and still empty
            self._remove(self._claiming, unreadable=True)
            self._claiming = None
        self._stop.set()
        heartbeat, self._heartbeat = self._heartbeat, None
        if heartbeat is not None:
            with contextlib.suppress(RuntimeError):   # not started: a Ctrl-C cut start() short
                heartbeat.join()

    def _create(self, path):
        with _writing(path):
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                return False
            try:
                os.write(fd, json.dumps({"pid": os.getpid(), "host": _HOST, "time": time.time(),
                                         "token": self.token}).encode())
            except BaseException:
                os.close(fd)
                path.unlink(missing_ok=True)
                raise
            os.close(fd)
        return True

    def _remove(self, name, unreadable=False):
        """Remove the claim file of ``name`` if it is this run's, or, with ``unreadable``, if it
        cannot be read: under the lock, whose holder alone makes claim files, that is one whose
        making was cut short, stale for every run (see :meth:`_is_stale`)."""
        path = self.folder / name
        with self._locked():
            owner = self._owner(path)
            if (owner is None and unreadable) or (owner is not None
                                                  and owner.get("token") == self.token):
                path.unlink(missing_ok=True)

    @staticmethod
    def _owner(path):
        try:
            owner = json.loads(path.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return None
        return owner if isinstance(owner, dict) else None

    def _is_stale(self, path, owner):
        try:
            age = time.time() - path.stat().st_mtime
        except FileNotFoundError:
            return True
        if owner is None or age > self.stale_after:   # unreadable: its writer died mid-write
            return True
        pid = owner.get("pid")
        return owner.get("host") == _HOST and isinstance(pid, int) and not _pid_alive(pid)

    def _beat(self, stop):
        while not stop.wait(self.stale_after / 4):
            for name in list(self._held):
                try:
                    os.utime(self.folder / name)
                except OSError:
                    pass


class _ClaimsOfARun:
    """The claim half of :class:`.ResultsStore`, shared by both stores: the methods go
    to the store's ``claims`` (a :class:`_Claims`)."""

    def claim(self, task_id):
        """Claim a task for this run (False if a live other run has it); see :class:`_Claims`."""
        return self.claims.acquire(task_id)

    def release(self, task_id):
        """Give up this run's claim on a task."""
        self.claims.release(task_id)

    def close(self):
        """Release this run's claims."""
        self.claims.close()
