"""A store that cannot be written: read-only (reading it, and a sweep with nothing left to
run, need no write access; an append is refused naming the path), or full (a one-line
error naming the path, exit code 3, nothing recorded as the task's failure: a rerun with
room computes it), on both stores, serial and on Dask.

A read-only store is made with ``chmod``; root ignores file modes, so as root the
reader runs in a child process without the capabilities that let it
(``CAP_DAC_OVERRIDE``, ``CAP_DAC_READ_SEARCH``).  A full disk is a file-size limit
(``RLIMIT_FSIZE``) in a child process: its writes past the limit fail with EFBIG,
as on a full disk with ENOSPC.
"""
import ctypes
import errno
import importlib.util
import json
import os
import resource
import signal
import sqlite3
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from test_db_store import STORES

from ase_granular.cli import EXIT_STORAGE_ERROR, EXIT_USER_ERROR
from ase_granular.sweep import (ReadOnlyStoreError, StorageError, Sweep, open_store, read_results,
                                run_sweep, tasks)
from ase_granular.sweep.errors import _writing

SWEEP = 'workflow = "jam"\n[grid]\nseed = [{seeds}]\n[fixed]\nn = 8\n'
CLI = [sys.executable, "-m", "ase_granular.cli", "sweep"]
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(
    [str(Path(__file__).parents[1])] + os.environ.get("PYTHONPATH", "").split(os.pathsep)))
HAS_DASK = importlib.util.find_spec("dask") is not None and \
    importlib.util.find_spec("distributed") is not None


@pytest.fixture(params=sorted(STORES))
def backend(request):
    return STORES[request.param]


def sweep_file(folder, seeds):
    path = Path(folder) / f"s{len(seeds)}.toml"
    path.write_text(SWEEP.format(seeds=", ".join(map(str, seeds))))
    return path


# ---------------------------------------------------------------- read-only
def _obey_file_modes():
    """In a child before exec: drop the capabilities that let root ignore file modes."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    for capability in (1, 2):                   # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if prctl(24, capability, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            os._exit(99)


def as_reader(argv, **kwargs):
    """``argv`` run by a process that file modes bind (root without its capabilities)."""
    return subprocess.run(argv, preexec_fn=_obey_file_modes if os.geteuid() == 0 else None,
                          capture_output=True, text=True, env=ENV, timeout=300, **kwargs)


def read_only(root):
    for folder, names, files in os.walk(root):
        for name in files + [folder]:
            path = Path(folder, name)
            path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def writable(root):
    for folder, names, files in os.walk(root):
        for name in files + [folder]:
            Path(folder, name).chmod(0o755)


def snapshot(root):
    """Every path under ``root`` with its size and modification time (nanoseconds)."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(Path(root).rglob("*"))} | {".": Path(root).stat().st_mtime_ns}


@pytest.fixture
def finished(tmp_path, backend):
    """A finished sweep of two tasks in ``tmp_path/ro``, made read-only; its sweep files and
    its records."""
    root = tmp_path / "ro"
    root.mkdir()
    store = backend.store(root)
    files = tmp_path / "files"
    files.mkdir()
    small, large = sweep_file(files, [0, 1]), sweep_file(files, [0, 1, 2])
    records = run_sweep(Sweep.from_file(small), store, client="serial", progress=False)
    assert [r["status"] for r in records] == ["ok", "ok"]
    read_only(root)
    probe = as_reader([sys.executable, "-c", f"open({str(root / 'probe')!r}, 'w')"])
    if probe.returncode == 0:
        writable(root)
        pytest.skip("file modes do not bind here (root with its capabilities)")
    yield store, small, large, records
    writable(root)


def test_a_read_only_store_reads_and_a_finished_sweep_reruns_writing_nothing(finished):
    store, small, large, records = finished
    root = Path(store).parent
    before = snapshot(root)
    code = (f"import json; from ase_granular.sweep import open_store, read_results\n"
            f"records = read_results({str(store)!r})\n"
            f"print(json.dumps(records))\n"
            f"for r in records: assert len(open_store({str(store)!r}).packing(r['id'])) == 8\n")
    read = as_reader([sys.executable, "-c", code])
    assert read.returncode == 0, read.stderr
    assert json.loads(read.stdout) == records
    rerun = as_reader(CLI + [str(small), "--store", str(store), "--serial", "--quiet"])
    assert rerun.returncode == 0, rerun.stderr
    assert rerun.stdout.startswith(f"2 tasks recorded in {open_store(store).path}, 0 failed")
    assert snapshot(root) == before                 # nothing made, nothing touched


@pytest.mark.parametrize("serial", [True, False])
def test_an_append_to_a_read_only_store_is_one_line_naming_it_and_exit_2(finished, serial):
    if not serial and not HAS_DASK:
        pytest.skip("no dask.distributed")
    store, small, large, records = finished
    before = snapshot(Path(store).parent)
    run = as_reader(CLI + [str(large), "--store", str(store), "--quiet"]
                    + (["--serial"] if serial else ["--workers", "1"]))
    assert run.returncode == EXIT_USER_ERROR, run.stderr
    lines = run.stderr.strip().splitlines()
    assert lines[-1].startswith("ase-granular sweep: error: the store cannot be written here "
                                "(Permission denied)")
    assert str(store) in lines[-1] and "Traceback" not in run.stderr
    assert snapshot(Path(store).parent) == before


def test_a_read_only_database_refuses_an_append_naming_it(finished, backend, tmp_path):
    """With its claims elsewhere: the database itself refuses (SQLite's error, named)."""
    store, *_ = finished
    claims = tmp_path / "claims"
    code = (f"from ase_granular.sweep import DbStore, JsonlStore, ReadOnlyStoreError\n"
            f"store = {'DbStore' if backend.name == 'db' else 'JsonlStore'}({str(store)!r}"
            f"{f', claims={str(claims)!r}' if backend.name == 'db' else ''})\n"
            f"try:\n    store.append({{'id': 'x', 'status': 'ok'}})\n"
            f"except ReadOnlyStoreError as error:\n    print(error)\n")
    run = as_reader([sys.executable, "-c", code])
    assert run.returncode == 0, run.stderr
    assert "the store cannot be written here" in run.stdout
    assert run.stdout.strip().endswith(str(open_store(store).path))


def test_a_database_without_tables_reads_as_empty_and_writes_nothing(tmp_path):
    for content in (b"", None):
        path = tmp_path / f"empty{content is None}.db"
        if content is None:
            sqlite3.connect(path).close()            # a file SQLite made, without tables
        else:
            path.write_bytes(content)
        before = snapshot(tmp_path)
        assert read_results(path) == [] and open_store(path).records() == {}
        assert snapshot(tmp_path) == before


def test_a_database_whose_tables_are_being_created_reads_as_it_becomes(tmp_path, monkeypatch):
    """ase.db creates its tables one statement at a time (Python's sqlite3 commits each
    CREATE TABLE at once), so a reader without the lock can meet ``systems`` before
    ``information``: it waits for the rest and, while they are missing, reads no
    records, writes nothing and never raises (ase.db's own reader said "no such table:
    information", seen on a loaded machine while a sweep started)."""
    import threading
    import time
    from ase.db.sqlite import init_statements
    from ase_granular.sweep import db as db_store
    monkeypatch.setattr(db_store, "_TABLES_WAIT", 0.2, raising=False)
    for done in range(1, len(init_statements)):        # every partial state of the schema
        path = tmp_path / f"partial{done}.db"
        with sqlite3.connect(path) as con:
            for statement in init_statements[:done]:
                con.execute(statement)
        before = snapshot(tmp_path)
        assert read_results(path) == [] and open_store(path).records() == {}
        assert snapshot(tmp_path) == before

    # tables completed while a reader waits: it reads the database as ase.db made it
    path = tmp_path / "completed.db"
    with sqlite3.connect(path) as con:
        con.execute(init_statements[0])
    monkeypatch.setattr(db_store, "_TABLES_WAIT", 5.0, raising=False)

    def complete():
        time.sleep(0.3)
        with sqlite3.connect(path) as con:
            for statement in init_statements[1:]:
                con.execute(statement)
    writer = threading.Thread(target=complete)
    writer.start()
    assert read_results(path) == []
    writer.join()


# ---------------------------------------------------------------- a full disk
@pytest.fixture(scope="module")
def compiled():
    """The kernels compiled and cached before any file-size limit (a limit would stop
    numba writing its cache too, which is not the store's business)."""
    tasks.warm_up()
    run_task = Sweep("jam", {"seed": [0]}, {"n": 8}).tasks()[0]
    assert tasks._run(tasks._WORKFLOW_FUNCTIONS["jam"], run_task, None)["status"] == "ok"


def _limit(size):
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return limit


def limited(argv, size):
    return subprocess.run(argv, preexec_fn=_limit(size), capture_output=True, text=True,
                          env=ENV, timeout=600)


MODES = {"serial": ["--serial"], "serial-timeout": ["--serial", "--timeout", "300"],
         "dask": ["--workers", "1"], "dask-timeout": ["--workers", "2", "--timeout", "300"]}
#: what is full, and how the sweep runs: a store's file is written by this process whatever
#: the mode; a packing (in a folder) by the task, here, in a task process, in a Dask worker or
#: in a task process of one (a database's packings are its rows: its file)
CASES = [("jsonl", "store", "serial"), ("jsonl", "store", "dask"), ("db", "store", "serial"),
         ("db", "store", "dask")] + [("jsonl", "packing", mode) for mode in sorted(MODES)]


@pytest.mark.parametrize("kind, full, mode", CASES)
def test_a_full_disk_is_one_line_exit_3_and_a_rerun_with_room_computes_the_rest(
        tmp_path, compiled, kind, full, mode):
    if mode.startswith("dask") and not HAS_DASK:
        pytest.skip("no dask.distributed")
    backend = STORES[kind]
    store = backend.store(tmp_path / "store")
    large = sweep_file(tmp_path, [0, 1, 2, 3])
    if full == "store":                              # two tasks done, then the file is full
        run_sweep(Sweep.from_file(sweep_file(tmp_path, [0, 1])), store, client="serial",
                  progress=False)
        path = open_store(store).path
        size = Path(path).stat().st_size + 50        # less than a record, more than a packing
        named = str(path)
    else:                                            # no packing fits (513 bytes)
        size, named = 300, str(Path(store) / "packings")
    before = read_results(store)
    run = limited(CLI + [str(large), "--store", str(store), "--quiet"] + MODES[mode], size)
    assert run.returncode == EXIT_STORAGE_ERROR, run.stderr
    assert "Traceback" not in run.stderr and "ERROR" not in run.stderr, run.stderr
    line = run.stderr.strip().splitlines()[-1]
    assert line.startswith("ase-granular sweep: error: the store cannot be written: the "), line
    assert "file is too large" in line or "disk I/O error" in line, line
    assert named in line, line
    after = read_results(store)
    assert [r for r in after if r["status"] != "ok"] == []      # no failure recorded
    assert after[:len(before)] == before
    records = run_sweep(Sweep.from_file(large), store, client="serial", progress=False)
    assert len(records) == 4 and all(r["status"] == "ok" for r in records)
    assert read_results(store) == records
    raw = backend.raw_records(store)
    assert sorted(r["id"] for r in raw) == sorted(r["id"] for r in records)   # each once
    if full == "packing":
        assert not [p for p in (Path(store) / "packings").iterdir() if ".tmp" in p.name]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO])
def test_a_packing_the_disk_cannot_take_is_not_the_tasks_failure(tmp_path, monkeypatch, code):
    """In this process (serial): a StorageError, nothing recorded, a rerun computes it."""
    def no_room(path, atoms):
        Path(path).write_text("3\n")
        raise OSError(code, os.strerror(code))

    sweep = Sweep("jam", {"seed": [0, 1]}, {"n": 8})
    with monkeypatch.context() as patch:
        patch.setattr(tasks, "write_packing", no_room)
        with pytest.raises(StorageError, match=r"the store cannot be written: .*extxyz$") as info:
            run_sweep(sweep, tmp_path, client="serial", progress=False)
    assert info.value.errno == code and not isinstance(info.value, PermissionError)
    assert read_results(tmp_path) == [] and list((tmp_path / "packings").iterdir()) == []
    records = run_sweep(sweep, tmp_path, client="serial", progress=False)
    assert [r["status"] for r in records] == ["ok", "ok"]


@pytest.mark.parametrize("raised, kind, code", [
    (OSError(errno.ENOSPC, "No space left on device"), StorageError, errno.ENOSPC),
    (OSError(errno.EDQUOT, "Disk quota exceeded"), StorageError, errno.EDQUOT),
    (OSError(errno.EFBIG, "File too large"), StorageError, errno.EFBIG),
    (OSError(errno.EIO, "Input/output error"), StorageError, errno.EIO),
    (PermissionError(errno.EACCES, "Permission denied", "x/y"), ReadOnlyStoreError, errno.EACCES),
    (OSError(errno.EROFS, "Read-only file system"), ReadOnlyStoreError, errno.EROFS),
    (sqlite3.OperationalError("database or disk is full"), StorageError, errno.ENOSPC),
    (sqlite3.OperationalError("disk I/O error"), StorageError, errno.EIO),
    (sqlite3.OperationalError("attempt to write a readonly database"), ReadOnlyStoreError,
     errno.EACCES),
])
def test_what_a_write_raises_becomes_a_storage_error_naming_the_path(raised, kind, code):
    if isinstance(raised, sqlite3.Error) and sys.version_info >= (3, 11):
        name = {"full": "SQLITE_FULL", "I/O": "SQLITE_IOERR_WRITE", "readonly": "SQLITE_READONLY"}
        raised.sqlite_errorname = next(v for k, v in name.items() if k in str(raised))
    with pytest.raises(kind) as info:
        with _writing(Path("store/file")):
            raise raised
    assert type(info.value) is kind and info.value.errno == code
    assert str(info.value).endswith(getattr(raised, "filename", None) or "store/file")
    assert isinstance(info.value, PermissionError) == (kind is ReadOnlyStoreError)


@pytest.mark.parametrize("raised", [FileNotFoundError(errno.ENOENT, "No such file", "f"),
                                    OSError("no errno"), sqlite3.OperationalError("locked"),
                                    ValueError("not a write")])
def test_other_errors_pass_unchanged(raised):
    with pytest.raises(type(raised)) as info:
        with _writing("store/file"):
            raise raised
    assert info.value is raised
