"""The folder store: one JSON line per record in ``<folder>/results.jsonl``, the packings
as extxyz files (:class:`JsonlStore`, the default store)."""
import fcntl
import os
from pathlib import Path

from ..io import read_packing
from .claims import CLAIM_STALE_AFTER, _Claims, _ClaimsOfARun
from .errors import _writing
from .records import _encode_record, _merge_record, _packing_of, _parse_record

RESULTS = "results.jsonl"


class JsonlStore(_ClaimsOfARun):
    """The records of a sweep in ``<root>/results.jsonl``, one JSON line each, the
    packings in ``<root>/packings/`` (extxyz) and the claims of the runs on it
    in ``<root>/claims/``.

    How it keeps the promises of :class:`.ResultsStore`:

    1. :meth:`append` returns once the line is on disk (fsync).
    2. Each record is one ``os.write`` of one line on an ``O_APPEND``
       descriptor, under an exclusive ``fcntl.flock`` of the file.
    3. A torn line (a writer killed mid-write) is never glued to a good one:
       under the lock, an append that finds the file not ending in a newline
       writes one first, so the torn piece stays a line of its own.
    4. The file is read as bytes and decoded line by line; a line that is not
       UTF-8, not JSON, or JSON that is not a record is skipped.  A last line
       complete but for its newline counts.
    5. :func:`.records._merge_record`, in file order.
    6. :class:`.claims._Claims` in ``<root>/claims/``.

    :meth:`records` reads incrementally: only the bytes appended since its last
    read.  It notices a file that was replaced, or cut below the point it had
    read (or changed just before it), and then reads it all again; a file cut
    and then grown back past that point between two reads can escape it, which
    appends alone never do (``records(full=True)`` always reads the whole
    file).  Locks are ``flock``: on a network file system they hold only if it
    supports them (NFSv4, Lustre with ``flock`` mounts).
    """

    def __init__(self, root, *, stale_after=CLAIM_STALE_AFTER):
        self.root = Path(root)
        self.path = self.root / RESULTS
        self.packings = self.root / "packings"
        self.claims = _Claims(self.root / "claims", stale_after)
        self._forget()

    def _forget(self):
        self._records = {}
        self._offset = 0       # bytes consumed: up to and including the last newline read
        self._mark = b""       # the bytes just before the offset, to detect a rewrite
        self._inode = None

    def append(self, record):
        """Append one record, durably, never glued to a torn line (see the promises above).

        A store that cannot be written raises a :class:`.ReadOnlyStoreError`, a full disk
        (or an I/O error) a :class:`.StorageError`, naming the file; a line cut short by
        it stays a torn line of its own (promise 3).
        """
        line = _encode_record(record)
        with _writing(self.path):
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                size = os.fstat(fd).st_size
                if size and os.pread(fd, 1, size - 1) != b"\n":
                    line = b"\n" + line          # terminate a torn last line first
                while line:
                    line = line[os.write(fd, line):]
                os.fsync(fd)
            finally:
                os.close(fd)                    # and with it the lock

    def records(self, *, full=False):
        """All records, one per task id (a dict id -> record, in order of first appearance);
        ``full``: read the whole file again."""
        if full:
            self._forget()
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            self._forget()
            return {}
        try:
            fcntl.flock(fd, fcntl.LOCK_SH)     # no half-written line of a live writer
            status = os.fstat(fd)
            if (status.st_ino != self._inode or status.st_size < self._offset
                    or os.pread(fd, len(self._mark), self._offset - len(self._mark)) != self._mark):
                self._forget()                 # truncated or rewritten: read it all again
                self._inode = status.st_ino
            new = _read_from(fd, self._offset, status.st_size)
        finally:
            os.close(fd)
        *lines, tail = new.split(b"\n")
        for line in lines:
            record = _parse_record(line)
            if record is not None:
                _merge_record(self._records, record)
        if lines:
            self._offset += len(new) - len(tail)
            self._mark = (self._mark + new[:len(new) - len(tail)])[-64:]
        out = dict(self._records)
        record = _parse_record(tail) if tail else None
        if record is not None:                # complete, but its newline was torn off
            _merge_record(out, record)
        return out

    def packing(self, task_id):
        """The packing of a task with an ok record, read from its extxyz file
        (:func:`ase_granular.io.read_packing`)."""
        return read_packing(_packing_of(self.records(), task_id)["packing"])


def _read_from(fd, offset, size):
    chunks = []
    while offset < size:
        chunk = os.pread(fd, min(size - offset, 1 << 24), offset)
        if not chunk:
            break
        chunks.append(chunk)
        offset += len(chunk)
    return b"".join(chunks)
