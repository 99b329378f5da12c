"""Sweep results in an ASE database (issue 15, part 5), and the two stores side by side.

The first part is what the store tests share: one adapter per store
(:class:`JsonlStoreFaults`, :class:`DbStoreFaults`) that names a store in a
folder, lists every record it holds (duplicates included), and does to it
what goes wrong in real life: a writer killed mid-write, junk, a record
written twice, the end of the store lost.  test_ensemble.py and
test_store_fuzz.py run their checks of the store's promises through both.

The rest is the database's own: the choice of store by name, rows as
packings with their radii, the key-value pairs and the ``ase db`` command
line on them, and writers killed or run side by side, on both stores.
"""
import importlib.util
import json
import os
import signal
import sqlite3
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from ase.db import connect

from ase_granular.sweep import (DbStore, JsonlStore, Sweep, db_key_value_pairs, open_store,
                                packing_from_row, read_results, run_sweep)


# ---------------------------------------------------------------- the stores, and their faults
def is_record(value):
    return (isinstance(value, dict) and isinstance(value.get("id"), str) and value["id"] != ""
            and isinstance(value.get("status"), str))


def parse(text):
    """The record in ``text`` (bytes or str), or None."""
    try:
        value = json.loads(text.decode("utf-8") if isinstance(text, bytes) else text)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    return value if is_record(value) else None


class JsonlStoreFaults:
    """A folder store, and what goes wrong with its file."""

    name = "jsonl"

    @staticmethod
    def store(folder):
        return Path(folder) / "store"

    @staticmethod
    def file(store):
        return Path(store) / "results.jsonl"

    def exists(self, store):
        return self.file(store).exists()

    @staticmethod
    def claims(store):
        return Path(store) / "claims"

    def texts(self, store):
        """What is stored, as the text of each record or not (lines)."""
        return self.file(store).read_bytes().split(b"\n")

    def raw_records(self, store):
        """Every record stored, duplicates included, in order."""
        return [r for r in map(parse, self.texts(store)) if r is not None]

    def _raw_append(self, store, data, *, new_line):
        path = self.file(store)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab") as f:
            if new_line and f.tell() and path.read_bytes()[-1:] != b"\n":
                f.write(b"\n")
            f.write(data)

    def tear(self, store, record, fraction=0.5):
        """A writer killed mid-write: a prefix of what an append writes."""
        data = json.dumps(record).encode()
        path = self.file(store)
        if path.exists() and path.stat().st_size and path.read_bytes()[-1:] != b"\n":
            data = b"\n" + data
        self._raw_append(store, data[:int(fraction * (len(data) - 1))], new_line=False)

    def junk(self, store, data, *, end=b"\n"):
        """A line that is not a record (``end``: its newline, or none: the store ends torn)."""
        self._raw_append(store, data + end, new_line=True)

    def duplicate(self, store, record):
        """``record`` written again, past the store's back."""
        self._raw_append(store, json.dumps(record).encode() + b"\n", new_line=True)

    def rewrite(self, store, records):
        """The store holding exactly ``records``, in this order."""
        self.file(store).write_bytes(b"".join(json.dumps(r).encode() + b"\n" for r in records))

    def last_position(self, store):
        """Where the last record written ends."""
        return self.file(store).stat().st_size - 1

    def position(self, store, record):
        """Where the one copy of ``record`` ends."""
        data, line = self.file(store).read_bytes(), json.dumps(record).encode()
        assert data.count(line) == 1                    # written whole, once, not interleaved
        return data.index(line) + len(line)

    def truncate(self, store, fraction):
        """Lose the end of the store; the records ending at or before the cut survive."""
        path = self.file(store)
        if not path.exists():
            return None
        cut = int(fraction * path.stat().st_size)
        os.truncate(path, cut)
        return cut


class DbStoreFaults:
    """An ASE database store, and what goes wrong with its rows."""

    name = "db"

    @staticmethod
    def store(folder):
        return Path(folder) / "sweep.db"

    def exists(self, store):
        return Path(store).exists()

    @staticmethod
    def claims(store):
        return Path(f"{store}.claims")

    @staticmethod
    def _rows(store):
        with sqlite3.connect(store) as con:
            return con.execute("SELECT id, data FROM systems ORDER BY id").fetchall()

    @staticmethod
    def _texts(store):
        """(row id, record text or None) of each row, in order."""
        out = []
        for row in connect(store, use_lock_file=False).select(sort="id"):
            try:
                text = row.data.get("record")
            except Exception:                           # data that does not decode
                text = None
            out.append((row.id, text if isinstance(text, str) else None))
        return out

    def texts(self, store):
        """What is stored, as the text of each row's record."""
        return [text for _, text in self._texts(store) if text is not None]

    def raw_records(self, store):
        return [r for r in map(parse, self.texts(store)) if r is not None]

    def tear(self, store, record, fraction=0.5):
        """A writer killed mid-transaction: a row written but never committed (a forked
        child dies inside its transaction; ``fraction``: how many of its rows it wrote)."""
        Path(store).parent.mkdir(parents=True, exist_ok=True)
        pid = os.fork()
        if pid == 0:                                   # pragma: no cover - the child
            try:
                with connect(store, use_lock_file=False) as db:
                    for _ in range(1 + int(3 * fraction)):
                        db.write(None, key_value_pairs={"task": record["id"]},
                                 data={"record": json.dumps(record)})
                    os._exit(0)                        # no commit: killed mid-write
            finally:
                os._exit(1)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0

    def junk(self, store, data, *, end=None):
        """A row that is not a record: its record text is junk (UTF-8 text), or its data
        column holds bytes that do not decode (anything else)."""
        db = connect(store, use_lock_file=False)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = None
        if text is not None:
            db.write(None, key_value_pairs={"note": "junk"}, data={"record": text})
            db.write(None, key_value_pairs={"note": "no data"})
        else:
            row = db.write(None, key_value_pairs={"note": "junk"}, data={"record": "x"})
            with sqlite3.connect(store) as con:
                con.execute("UPDATE systems SET data=? WHERE id=?", (data, row))

    def duplicate(self, store, record):
        connect(store, use_lock_file=False).write(None, data={"record": json.dumps(record)})

    def rewrite(self, store, records):
        db = connect(store, use_lock_file=False)
        db.delete([row.id for row in db.select()])
        for r in records:
            db.write(None, data={"record": json.dumps(r)})

    def last_position(self, store):
        return self._rows(store)[-1][0]

    def position(self, store, record):
        ids = [i for i, text in self._texts(store) if text is not None and parse(text) == record]
        assert len(ids) == 1                             # written whole, once
        return ids[0]

    def truncate(self, store, fraction):
        """Lose the last rows (as a file loses its end); rows with ids up to the cut survive."""
        if not Path(store).exists():
            return None
        rows = self._rows(store)
        if not rows:
            return None
        cut = int(fraction * rows[-1][0])
        db = connect(store, use_lock_file=False)
        db.delete([i for i, _ in rows if i > cut])
        return cut


STORES = {"jsonl": JsonlStoreFaults(), "db": DbStoreFaults()}


@pytest.fixture(params=sorted(STORES))
def backend(request):
    return STORES[request.param]


# ---------------------------------------------------------------- choosing a store
def test_the_store_is_chosen_by_its_name_or_by_backend(tmp_path):
    assert type(open_store(tmp_path / "sweep")) is JsonlStore
    assert type(open_store(tmp_path / "sweep.db")) is DbStore
    assert type(open_store(str(tmp_path / "x.sqlite"), "db")) is DbStore
    assert type(open_store(tmp_path / "folder.db", backend="jsonl")) is JsonlStore
    store = DbStore(tmp_path / "x.sqlite")
    assert open_store(store) is store
    # an SQLite file of any name, read back by ase.db
    sweep = Sweep("jam", {"seed": [0]}, {"n": 8})
    (record,) = run_sweep(sweep, tmp_path / "x.sqlite", backend="db", client="serial",
                          progress=False)
    assert record["status"] == "ok" and "packing" not in record
    assert connect(str(tmp_path / "x.sqlite"), type="db").get(task=record["id"]).n == 8
    with pytest.raises(ValueError, match=r"backend must be one of \('jsonl', 'db'\)"):
        open_store(tmp_path / "s", "sqlite")
    with pytest.raises(ValueError, match="a store object is used as it is"):
        open_store(store, "db")
    with pytest.raises(TypeError, match="store must be a folder, a database name or URL"):
        open_store(42)
    with pytest.raises(ValueError, match="claims= is for a database store"):
        open_store(tmp_path / "s", claims=tmp_path / "c")


def test_a_database_server_needs_a_shared_claims_folder_and_its_backend(tmp_path):
    url = "postgresql://user@localhost:5432/sweeps"
    with pytest.raises(ValueError, match=r"needs claims=<folder>: a folder on a file system"):
        open_store(url)
    store = open_store(url, claims=tmp_path / "claims")
    assert type(store) is DbStore and store.path == url
    if importlib.util.find_spec("ase_db_backends") is None:      # as here: the fix is named
        with pytest.raises(ImportError, match="pip install ase-db-backends"):
            store.records()


# ---------------------------------------------------------------- rows
MODULI = Sweep("moduli", {"n": [16, 32], "pressure": [1e-2, 1e-3]}, {"seed": 1})


@pytest.fixture(scope="module")
def moduli_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("moduli") / "sweep.db"
    return path, run_sweep(MODULI, path, client="serial", progress=False)


def test_ase_db_queries_the_sweep_by_parameters_and_shows_its_figures(moduli_db):
    path, records = moduli_db
    assert [r["status"] for r in records] == ["ok"] * 4
    # the query of issue 15, with the records' own names for Z and G
    out = subprocess.run(["ase", "db", str(path), "n=32,pressure=1e-3", "-c",
                          "phi,Z,shear_modulus", "--csv"],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    (want,) = [r["figures"] for r in records if r["params"]["n"] == 32
               and r["params"]["pressure"] == 1e-3]
    assert out[0] == "phi, Z, shear_modulus"
    assert [float(x) for x in out[1].split(",")] == [want["phi"], want["Z"],
                                                    want["shear_modulus"]]
    assert len(out) == 2                                 # one row matched
    table = subprocess.run(["ase", "db", str(path), "n=32,pressure=1e-3", "-c",
                            "phi,Z,shear_modulus"], capture_output=True, text=True,
                           check=True).stdout
    assert "Rows: 1" in table and "shear_modulus" in table
    count = subprocess.run(["ase", "db", str(path), "status=ok", "--count"],
                           capture_output=True, text=True, check=True).stdout
    assert "4 rows" in count


def test_a_row_is_the_packing_with_its_radii_and_the_record(tmp_path, moduli_db):
    from ase_granular import GranularCalculator
    path, records = moduli_db
    folder = run_sweep(MODULI, tmp_path / "folder", client="serial", progress=False)
    assert [r["figures"] for r in folder] == [r["figures"] for r in records]   # bit for bit
    db, store = connect(path), open_store(path)
    for record, other in zip(records, folder):
        row = db.get(task=record["id"])
        atoms = packing_from_row(row)
        same = JsonlStore(tmp_path / "folder").packing(other["id"])
        assert np.array_equal(atoms.positions, same.positions)
        assert np.array_equal(atoms.arrays["radius"], same.arrays["radius"])
        assert np.array_equal(atoms.cell.array, same.cell.array)
        assert list(atoms.pbc) == list(same.pbc)
        assert np.array_equal(store.packing(record["id"]).arrays["radius"], same.arrays["radius"])
        atoms.calc = GranularCalculator(alpha=record["params"]["alpha"])
        assert atoms.get_potential_energy() == pytest.approx(record["figures"]["energy"],
                                                             rel=1e-12)
        assert json.loads(row.data["record"]) == record
        pairs = row.key_value_pairs
        assert pairs["task"] == record["id"] and pairs["status"] == "ok"
        assert pairs["workflow"] == "moduli" and pairs["n"] == record["params"]["n"]
        assert pairs["pressure"] == record["params"]["pressure"]          # the target
        assert pairs["measured_pressure"] == record["figures"]["pressure"]
        assert pairs["measured_energy"] == record["figures"]["energy"]
        assert pairs["shear_modulus"] == record["figures"]["shear_modulus"]


def test_a_failed_task_is_a_row_with_its_error_and_traceback(tmp_path):
    path = tmp_path / "sweep.db"
    (record,) = run_sweep(Sweep("jam", {"pressure": [1e-300]}, {"n": 8}), path,
                          client="serial", progress=False)       # below the floor: fails
    assert record["status"] == "error"
    row = connect(path).get(task=record["id"])
    assert row.natoms == 0 and row.status == "error"
    assert "raise the target pressure to at least" in row.error
    assert "Traceback" in json.loads(row.data["record"])["traceback"]
    with pytest.raises(ValueError, match="no radii .* not the packing of a finished task"):
        packing_from_row(row)
    with pytest.raises(ValueError, match="has no packing: its record is 'error'"):
        open_store(path).packing(record["id"])
    with pytest.raises(KeyError, match="no record of task"):
        open_store(path).packing("0123")


def test_key_value_pairs_keep_to_the_rules_of_ase_db(tmp_path):
    record = {"id": "1234567890123456", "status": "ok", "seconds": 1.5,
              "params": {"workflow": "jam", "n": 8, "pressure": 1e-5, "seed": 2 ** 70},
              "figures": {"pressure": 1.01e-5, "energy": 0.5, "fmax": 1e-9, "phi": 0.84,
                          "Z": 4.0, "B": 0.1, "odd": None, "curve": [1, 2], "table": {"a": 1},
                          "label": "soft", "number_text": "1e5", "flag": True, "two words": 1,
                          "measured_phi": 3.0}}
    pairs = db_key_value_pairs(record)
    assert pairs == {"task": 1234567890123456, "status": "ok", "workflow": "jam", "n": 8,
                     "pressure": 1e-5, "seconds": 1.5, "measured_pressure": 1.01e-5,
                     "measured_energy": 0.5, "measured_fmax": 1e-9, "phi": 0.84, "Z": 4.0,
                     "measured_B": 0.1, "label": "soft", "number_text": 1e5, "flag": True,
                     "measured_phi": 3.0}
    from ase.db.core import check
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check(pairs)                                  # ase.db takes every one, silently
    store = DbStore(tmp_path / "odd.db")
    store.append(record)
    assert list(store.records().values()) == [record]   # the record itself, all of it
    out = subprocess.run(["ase", "db", str(tmp_path / "odd.db"), "task=1234567890123456",
                          "-c", "task,measured_B,label,number_text", "--csv"],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert out == ["task, measured_B, label, number_text",
                   "1234567890123456, 0.1, soft, 100000.0"]


# ---------------------------------------------------------------- writers killed, writers side by side
WRITER = """
import pathlib, sys, time
from ase_granular.sweep import open_store
store, tag, count, start, writers = sys.argv[1:]
store = open_store(store)
pathlib.Path(start, tag).touch()
while len(list(pathlib.Path(start).iterdir())) < int(writers):   # start together
    time.sleep(0.002)
for i in range(int(count)):
    store.append({"id": f"{tag}{i}", "status": "ok", "params": {"i": i}, "figures": {"x": i / 7}})
    print(f"{tag}{i}", flush=True)       # after append returned: it is on disk
"""


def writer(store, tag, count, start, writers=1, **popen):
    Path(start).mkdir(exist_ok=True)
    return subprocess.Popen([sys.executable, "-c", WRITER, str(store), tag, str(count),
                             str(start), str(writers)], **popen)


def test_a_writer_killed_mid_write_loses_nothing_it_wrote(tmp_path, backend):
    store = backend.store(tmp_path)
    proc = writer(store, "k", 100000, tmp_path / "start", stdout=subprocess.PIPE, text=True)
    done = [proc.stdout.readline().strip() for _ in range(50)]
    proc.send_signal(signal.SIGKILL)
    done += proc.stdout.read().split()
    proc.wait()
    got = {r["id"] for r in read_results(store)}
    assert set(done) <= got and len(got) - len(done) <= 1   # at most the one not yet reported
    open_store(store).append({"id": "after", "status": "ok"})
    raw = backend.raw_records(store)
    assert len(raw) == len({r["id"] for r in raw}) == len(got) + 1   # each once, none damaged
    if backend.name == "db":
        with sqlite3.connect(store) as con:
            assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert not Path(f"{store}.lock").exists()     # no lock file left to wait on


def test_writers_in_several_processes_never_damage_one_another(tmp_path, backend):
    store = backend.store(tmp_path)
    procs = [writer(store, tag, 40, tmp_path / "start", 2, stdout=subprocess.DEVNULL)
             for tag in "ab"]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    raw = backend.raw_records(store)
    assert sorted(r["id"] for r in raw) == sorted(f"{t}{i}" for t in "ab" for i in range(40))
    for tag in "ab":                                    # each writer's records in its order
        assert [r["params"]["i"] for r in raw if r["id"].startswith(tag)] == list(range(40))
    # (whether the two writers' records interleave is up to the scheduler: on a loaded
    # machine one may finish before the other starts, so it is not asserted)


# ---------------------------------------------------------------- stores written by earlier code
#: A folder and a database written by ase-granular 0.1's ``ase_granular.ensemble`` (the sweep
#: code before it became the ``sweep`` package), from this folder, with
#: ``run_sweep(OLD_SWEEP, "jam")`` and ``run_sweep(OLD_SWEEP, "jam.db")`` (``client="serial"``;
#: the database VACUUMed and gzipped to keep it small), and in ``records.json`` what that
#: code's ``read_results`` gave for each.
OLD_STORES = Path(__file__).parent / "data" / "sweep-store-0.1"
OLD_SWEEP = Sweep("jam", {"seed": [0, 1], "pressure": [1e-2, 1e-3]}, {"n": 16})


def test_stores_written_by_the_ensemble_module_read_back_unchanged(tmp_path, monkeypatch):
    import gzip
    import shutil
    shutil.copytree(OLD_STORES / "jam", tmp_path / "jam")
    with gzip.open(OLD_STORES / "jam.db.gz") as f:
        (tmp_path / "jam.db").write_bytes(f.read())
    expected = json.loads((OLD_STORES / "records.json").read_text())
    monkeypatch.chdir(tmp_path)        # the folder's records name their packings from here
    assert [len(expected[name]) for name in ("jam", "jam.db")] == [4, 4]
    for name in ("jam", "jam.db"):
        assert read_results(name) == expected[name]
    folder, db = open_store("jam"), open_store("jam.db")
    for record in expected["jam"]:     # the same packings in both, bit for bit
        a, b = folder.packing(record["id"]), db.packing(record["id"])
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.cell, b.cell)
        assert np.array_equal(a.arrays["radius"], b.arrays["radius"]) and len(a) == 16
    before = (tmp_path / "jam" / "results.jsonl").read_bytes(), len(connect("jam.db"))
    for name in ("jam", "jam.db"):     # the same tasks (ids): a rerun computes none of them
        assert run_sweep(OLD_SWEEP, name, client="serial", progress=False) == expected[name]
    assert ((tmp_path / "jam" / "results.jsonl").read_bytes(), len(connect("jam.db"))) == before
