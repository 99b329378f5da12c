"""The database store: one row per record of an ASE database (:class:`DbStore`), the
packing as the row's atoms, parameters and figures as key-value pairs for ``ase db``."""
import contextlib
import math
import os
import sqlite3
import warnings
from pathlib import Path

import numpy as np

from .claims import CLAIM_STALE_AFTER, _Claims, _ClaimsOfARun
from .errors import _writing
from .records import _encode_record, _merge_record, _packing_of, _parse_record

DB_SERVER_SCHEMES = ("postgresql://", "postgres://", "mysql://", "mariadb://")
_INT64 = 2 ** 63


class DbStore(_ClaimsOfARun):
    """The records of a sweep as rows of an ASE database (:mod:`ase.db`): an
    SQLite file, or a database server (a ``postgresql://``, ``mysql://`` or
    ``mariadb://`` URL; ase.db needs the ``ase-db-backends`` package for those).

    One row per record appended:

    - its atoms: the task's packing (positions, cell, pbc) for an ok record,
      an empty Atoms otherwise.  ase.db keeps no per-atom arrays of its own
      (``arrays['radius']`` would be lost), so the radii are in
      ``row.data['radius']``; :func:`packing_from_row` puts them back;
    - key-value pairs for ``ase db`` and ``db.select`` queries: the
      parameters, the figures, ``task``, ``status``, ``seconds`` and
      ``error`` (the mapping: :func:`db_key_value_pairs`);
    - ``row.data['record']``: the record itself as JSON text, with the
      traceback of a failed task.  :meth:`records` reads this, so both stores
      return equal records (the key-value pairs are an index for queries;
      editing them does not change a record).

    How it keeps the promises of :class:`.ResultsStore`:

    1. Each append is one ase.db write: one SQLite transaction, committed
       (and synced to disk: SQLite's default ``synchronous=FULL``) before
       :meth:`append` returns.
    2. SQLite's own locks serialise the writers of all processes (each waits
       up to ase.db's 20 s timeout); the tables are created under the claims'
       file lock (ase.db does not create them atomically), by the first
       append.  ase.db's lock
       file (``<name>.lock``) is not used: a writer killed while holding it
       leaves it behind, and every later write would wait on it forever.
    3. A writer killed mid-transaction leaves a journal that the next
       connection rolls back: its row is absent and nothing else is touched.
    4. A row that is not a record is skipped: no ``data['record']``, data that
       does not decode, or text that is not a record (rows added by hand or by
       other programs).
    5. :func:`.records._merge_record`, in the order of row ids.
    6. :class:`.claims._Claims` in ``claims``.

    :meth:`records` reads incrementally: the rows with ids above the last one
    read (SQLite never reuses a row id); rows deleted since are noticed by the
    row count, and then all rows are read again; as many rows deleted as added
    between two reads can escape it (``records(full=True)`` always reads them
    all).  SQLite's locks are POSIX locks: two runs on one database file on a
    network file system are only as safe as its POSIX locks are (SQLite's own
    warning); one run at a time is safe, since only its client writes.

    Reading an SQLite file writes nothing, not even the claims' lock: a store
    on a read-only file system, or someone else's, reads (a file without the
    tables yet holds no records); an append there raises a
    :class:`.ReadOnlyStoreError` naming the path, and a full disk (or an I/O
    error) a :class:`.StorageError`.  On a server the tables are created
    under the claims' lock by reads too (ase.db creates them on connecting).

    Parameters
    ----------
    name : str or pathlib.Path
        An SQLite file (any name; :func:`.open_store` picks this store for
        names ending in ``.db``) or a server URL.
    claims : str or pathlib.Path, optional
        The folder of the claims (files, see :class:`.claims._Claims`).  Default
        ``<name>.claims`` next to an SQLite file; a server URL needs one that
        every run on the database can reach.
    stale_after : float
        Seconds without a heartbeat after which a claim is stale.
    """

    packings = None    # a task's packing travels with its record, and is stored as its row's atoms

    def __init__(self, name, *, claims=None, stale_after=CLAIM_STALE_AFTER):
        if not isinstance(name, (str, os.PathLike)):
            raise TypeError(f"a database name must be a str or a path, got {type(name).__name__}")
        self.server = str(name).startswith(DB_SERVER_SCHEMES)
        self.path = str(name) if self.server else Path(name)
        if claims is None:
            if self.server:
                raise ValueError(f"a database server ({self.path}) needs claims=<folder>: a "
                                 "folder on a file system that every run on this database "
                                 "shares (claims are files)")
            claims = Path(f"{self.path}.claims")
        self.claims = _Claims(claims, stale_after)
        self._db = None
        self._forget()

    def _forget(self):
        self._records = {}
        self._rows = {}        # task id -> id of the row of the record kept
        self._seen = 0         # rows read, records or not
        self._last = 0         # the highest row id read

    def _database(self, *, create=False):
        """The ase.db connection; with ``create``, the tables created if need be (under the
        claims' lock: one run at a time).  Without, an SQLite file is only read, and
        one without the tables yet gives None (no records)."""
        if self._db is None:
            if not (create or self.server or _has_tables(self.path)):
                return None
            from ase.db import connect
            try:
                db = connect(str(self.path), type="extract_from_name" if self.server else "db",
                             use_lock_file=False)
            except ImportError as error:
                raise ImportError(f"{self.path}: ase.db needs the ase-db-backends package for a "
                                  f"database server (pip install ase-db-backends): {error}") \
                    from error
            if create or self.server:
                with self.claims._locked(), _writing(self.path):
                    db.count()
            else:
                db.count()       # the tables are there: ase.db only reads
            self._db = db
        return self._db

    def append(self, record):
        """Write one record as one row (see the class docstring); an Atoms under
        ``record["atoms"]`` becomes the row's atoms, with its radii in the row's data."""
        record = dict(record)
        atoms = record.pop("atoms", None)
        data = {"record": _encode_record(record).decode("ascii")}
        if atoms is None:
            from ase import Atoms
            atoms = Atoms()
        elif "radius" in atoms.arrays:
            data["radius"] = np.array(atoms.arrays["radius"], dtype=float)
        db = self._database(create=True)
        with _writing(self.path):
            db.write(atoms, key_value_pairs=db_key_value_pairs(record), data=data)

    def records(self, *, full=False):
        """All records, one per task id (a dict id -> record, in order of first appearance),
        as appended; ``full``: read every row again."""
        if full:
            self._forget()
        db = None if not self.server and not self.path.exists() else self._database()
        if db is None:
            self._forget()
            return {}
        count = db.count()
        rows = list(db.select(f"id>{self._last}", sort="id")) if count != self._seen else []
        if count != self._seen + len(rows):     # rows were deleted: read them all again
            self._forget()
            rows = list(db.select(sort="id"))
        for row in rows:
            self._seen += 1
            self._last = max(self._last, row.id)
            record = _row_record(row)
            if record is not None and _merge_record(self._records, record):
                self._rows[record["id"]] = row.id
        return dict(self._records)

    def packing(self, task_id):
        """The packing of a task with an ok record: its row's atoms with its radii
        (:func:`packing_from_row`)."""
        _packing_of(self.records(), task_id)
        return packing_from_row(self._database().get(id=self._rows[task_id]))


#: how long a reader waits for tables another process is creating (seconds)
_TABLES_WAIT = 5.0


def _has_tables(path):
    """Whether the SQLite file ``path`` has ase.db's tables, read without writing (a file
    that is not a database says True: ase.db's own read then says what it is).

    ase.db creates its tables one statement at a time, and Python's sqlite3 commits
    each ``CREATE TABLE`` at once, so a reader that takes no lock can see ``systems``
    before ``information`` and its ``version`` row, which come last (ase.db's own
    reader then fails: "no such table: information").  Tables whose ``version``
    row is missing are being created: the reader waits for them (up to
    :data:`_TABLES_WAIT` s) and, should they stay incomplete, reads no records.
    """
    import time
    uri = f"{Path(path).resolve().as_uri()}?mode=ro"
    deadline = time.monotonic() + _TABLES_WAIT
    while True:
        try:
            with contextlib.closing(sqlite3.connect(uri, uri=True, timeout=20)) as con:
                names = {row[0] for row in con.execute("SELECT name FROM sqlite_master")}
                if "systems" not in names:
                    return False
                if "user_index" in names:            # ase.db's first version: complete
                    return True
                if "information" in names and con.execute(
                        "SELECT COUNT(*) FROM information WHERE name='version'").fetchone()[0]:
                    return True
        except sqlite3.DatabaseError:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)


def _row_record(row):
    """The record a row holds in ``row.data['record']``, or None (promise 4)."""
    try:
        text = row.data.get("record")
    except Exception:      # data that does not decode: not a row of this store
        return None
    return _parse_record(text) if isinstance(text, str) else None


def packing_from_row(row):
    """The packing of a row of a :class:`DbStore`: an Atoms with ``arrays['radius']``.

    ase.db keeps positions, cell and pbc but no per-atom arrays of its own, so
    the store keeps the radii in ``row.data['radius']``; this is
    ``row.toatoms()`` with them put back, ready for a ``GranularCalculator``::

        from ase.db import connect
        for row in connect("sweep.db").select(n=256, pressure=1e-5, status="ok"):
            atoms = packing_from_row(row)

    Raises ValueError for a row without radii (a failed task, or a row that
    is not a store's) and for radii that do not match its atoms.
    """
    radius = row.data.get("radius")
    if radius is None:
        raise ValueError(f"row {row.id} has no radii (row.data['radius']): not the packing of a "
                         f"finished task (its status: {row.get('status')!r})")
    atoms = row.toatoms()
    radius = np.array(radius, dtype=float)
    if radius.shape != (len(atoms),):
        raise ValueError(f"row {row.id}: {radius.shape} radii for {len(atoms)} atoms")
    atoms.set_array("radius", radius)
    return atoms


def db_key_value_pairs(record):
    """The key-value pairs of a record's row in a :class:`DbStore`.

    - ``task`` (the task id), ``status``, ``seconds`` and, for a failed
      task, ``error`` (its traceback is in the record, ``row.data['record']``);
    - each parameter under its own name: ``workflow``, ``n``, ``pressure``
      (the target), ``seed``, ``alpha``, ...;
    - each figure under its own name (``phi``, ``Z``, ``Z_stable``,
      ``shear_modulus``, ...), unless that name is taken (by a parameter:
      ``pressure``) or is not allowed as a key by ase.db (reserved:
      ``energy``, ``fmax``; a chemical symbol or formula such as ``B``; not a
      word), then as ``measured_<name>``: the jam figures ``pressure``,
      ``energy`` and ``fmax`` are ``measured_pressure``, ``measured_energy``
      and ``measured_fmax``.

    ase.db holds numbers, strings and booleans only.  A value it cannot hold
    is left out (it stays in the record): None (a figure that was NaN or
    infinite), a list or a dict, an integer beyond 64 bits.  A string that
    ase.db would read as a number (a task id of digits only) is stored as
    that number, as ``ase db`` reads ``task=<id>`` on its command line.
    """
    pairs = {}

    def put(key, value):
        value = _db_value(value)
        if value is None or key in pairs or not _db_key_allowed(key):
            return False
        pairs[key] = value
        return True

    put("task", record["id"])
    put("status", record["status"])
    for name, value in (record.get("params") or {}).items():
        put(name, value)
    put("seconds", record.get("seconds"))
    put("error", record.get("error"))
    figures = record.get("figures")
    for name, value in (figures if isinstance(figures, dict) else {}).items():
        if not put(name, value):
            put(f"measured_{name}", value)
    return pairs


def _db_value(value):
    """``value`` as ase.db holds it in a key-value pair, or None if it cannot."""
    if isinstance(value, str):
        from ase.db.core import convert_str_to_int_float_bool_or_str
        value = convert_str_to_int_float_bool_or_str(value)   # ase.db's own reading
        if isinstance(value, str):
            return value
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value if -_INT64 <= value < _INT64 else None
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return None


def _db_key_allowed(key):
    """Whether ase.db takes ``key`` as a key (its own check, its warnings as refusals)."""
    from ase.db.core import check
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            check({key: 0})
        except (ValueError, UserWarning):
            return False
    return True
