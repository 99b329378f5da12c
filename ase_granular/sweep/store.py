"""The store protocol (:class:`ResultsStore`: what :func:`.run_sweep` needs of a store, and
what every store promises), and the choice of a store by its name (:func:`open_store`).

One backend a module: :mod:`~ase_granular.sweep.jsonl` (a folder of JSON lines,
the default) and :mod:`~ase_granular.sweep.db` (an ASE database).
"""
import os
import typing
from pathlib import Path

from .db import DB_SERVER_SCHEMES, DbStore
from .jsonl import JsonlStore


@typing.runtime_checkable
class ResultsStore(typing.Protocol):
    """What :func:`.run_sweep` needs of a results store, and what every store promises.

    Implemented by :class:`.JsonlStore` (a folder, the default) and
    :class:`.DbStore` (an ASE database); :func:`open_store` picks one by name.
    A record is a dict with a non-empty string ``id`` (the task's) and a string
    ``status`` (``"ok"``, ``"error"`` or ``"timeout"``), with ``params`` and
    ``seconds``, and either ``figures`` (and, in a folder, ``packing``: the
    path of its extxyz file) or ``error`` (and ``traceback``).

    The promises (each store says how it keeps them; the tests put both
    stores through the same checks):

    1. :meth:`append` returns once the record is on disk; every later read
       returns it, once (unless the store is cut or edited by hand).
    2. Appends from any number of processes never interleave or damage one
       another.  Only strict JSON is stored (no NaN or Infinity).
    3. A writer killed mid-append leaves nothing that hides or damages
       another record, earlier or later.
    4. Reading never raises on the content: whatever is not a record (torn,
       junk, not UTF-8, JSON that is not a dict with a non-empty string
       ``id`` and a string ``status``) is skipped.
    5. One record per task id (see :func:`.records._merge_record`).
    6. Each task is run by one run at a time (see :class:`.claims._Claims`).

    Attributes
    ----------
    path : pathlib.Path or str
        Where the records are: a file, or a database server URL.
    packings : pathlib.Path or None
        The folder a task writes its packing to (extxyz), or None: the
        packing travels with the record, as an Atoms under ``"atoms"``, and
        :meth:`append` stores it.
    """

    path: typing.Any
    packings: typing.Any

    def append(self, record):
        """Store one record (promises 1 to 3)."""

    def records(self, *, full=False):
        """All records, one per task id: a dict id -> record, in order of first appearance.

        ``full``: read everything again, not only what was added since the last read.
        """

    def packing(self, task_id):
        """The packing of a task with an ok record: an Atoms with ``arrays['radius']``."""

    def claim(self, task_id):
        """Claim a task for this run; False if a live other run holds it (promise 6)."""

    def release(self, task_id):
        """Give up this run's claim on a task."""

    def close(self):
        """Release this run's claims."""


BACKENDS = ("jsonl", "db")


def open_store(store, backend=None, *, claims=None):
    """The results store named by ``store``.

    Parameters
    ----------
    store : str, pathlib.Path or ResultsStore
        A folder (:class:`.JsonlStore`), a name ending in ``.db`` or a
        database server URL (:class:`.DbStore`), or a store, returned as it is.
    backend : {None, "jsonl", "db"}
        None: chosen by the name, as above; ``"jsonl"`` or ``"db"``: that
        store whatever the name (e.g. an SQLite file named ``results.sqlite``).
    claims : str or pathlib.Path, optional
        For a database: the folder of the claims (see :class:`.DbStore`);
        needed for a server URL.

    Returns
    -------
    ResultsStore
    """
    if backend is not None and backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS} or None (chosen by the name), "
                         f"got {backend!r}")
    if isinstance(store, ResultsStore):
        if backend is not None or claims is not None:
            raise ValueError("backend= and claims= are for a store given by name; a store "
                             "object is used as it is: leave them out")
        return store
    if not isinstance(store, (str, os.PathLike)):
        raise TypeError(f"store must be a folder, a database name or URL, or a store "
                        f"(JsonlStore, DbStore), got {type(store).__name__}")
    name = os.fspath(store)
    if backend is None:
        backend = "db" if name.endswith(".db") or name.startswith(DB_SERVER_SCHEMES) else "jsonl"
    if backend == "db":
        return DbStore(store, claims=claims)
    if claims is not None:
        raise ValueError(f"claims= is for a database store; the folder store {name} keeps its "
                         f"claims in {Path(name) / 'claims'}: leave claims out, or name a "
                         f"database (a name ending in .db, or backend='db')")
    return JsonlStore(store)


def read_results(store, backend=None):
    """The records of a store (``store`` and ``backend`` as in :func:`open_store`), one per
    task id, in order of first appearance, from a full read.

    What is not a record (a torn, junk or non-UTF-8 line; a row without a
    record) is skipped; of several records of one task, an ok one is kept
    over one that is not, and otherwise the last one (see :func:`.records._merge_record`).
    """
    return list(open_store(store, backend).records(full=True).values())
