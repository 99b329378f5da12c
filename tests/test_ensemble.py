"""Sweeps on Dask: resumable, failures recorded, the same numbers as a serial run.

The tests of the store's promises run on both stores (a folder of JSON lines,
an ASE database: the ``backend`` fixture and the adapters of test_db_store.py).
"""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")

from test_db_store import STORES  # noqa: E402

from ase_granular.sweep import Sweep, open_store, read_results, run_sweep, task_id  # noqa: E402

SWEEP = Sweep("jam", {"seed": [0, 1, 2], "pressure": [1e-2, 1e-3]}, {"n": 16})


def figures(records):
    return {r["id"]: r["figures"] for r in records if r["status"] == "ok"}


@pytest.fixture(params=sorted(STORES))
def backend(request):
    """A store's kind and what can go wrong with it (see test_db_store.py)."""
    return STORES[request.param]


def packing(store, record):
    return open_store(store).packing(record["id"])


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    return run_sweep(SWEEP, tmp_path_factory.mktemp("serial"), client="serial", progress=False)


def test_tasks_are_deterministic_and_named_by_their_parameters():
    tasks = SWEEP.tasks()
    assert len(tasks) == 6 and len({t["id"] for t in tasks}) == 6
    assert [t["id"] for t in tasks] == [t["id"] for t in SWEEP.tasks()]
    params = {k: v for k, v in tasks[0].items() if k != "id"}
    assert task_id(dict(reversed(list(params.items())))) == tasks[0]["id"]


def test_local_cluster_equals_serial(tmp_path, serial, backend):
    store = backend.store(tmp_path)
    records = run_sweep(SWEEP, store, workers=2, progress=False)
    assert all(r["status"] == "ok" for r in records) and len(records) == 6
    assert figures(records) == figures(serial)      # bit for bit
    for r in records:
        atoms = packing(store, r)
        assert len(atoms) == 16 and "radius" in atoms.arrays
        assert r["figures"]["pressure"] == pytest.approx(r["params"]["pressure"], rel=1e-2)


def test_a_failing_task_is_recorded_and_the_rest_complete(tmp_path, backend):
    # below the double-precision floor: a failure of the task itself, found only on its
    # packing (a value every packing would refuse is refused before the sweep starts)
    sweep = Sweep("jam", {"pressure": [1e-2, 1e-300, 1e-3]}, {"n": 16})
    store = backend.store(tmp_path)
    records = run_sweep(sweep, store, workers=2, progress=False)
    status = {r["params"]["pressure"]: r["status"] for r in records}
    assert status == {1e-2: "ok", 1e-300: "error", 1e-3: "ok"}
    bad = next(r for r in records if r["status"] == "error")
    assert "raise the target pressure to at least" in bad["error"]
    # a second run does not retry it unless asked
    again = run_sweep(sweep, store, client="serial", progress=False)
    assert len(read_results(store)) == 3 and len(again) == 3
    assert len(backend.raw_records(store)) == 3


def test_killed_sweep_resumes_with_only_the_missing_tasks(tmp_path, serial, backend):
    sweep = Sweep("jam", {"seed": list(range(12)), "pressure": [1e-2, 1e-3]}, {"n": 16})
    spec = tmp_path / "sweep.json"
    spec.write_text(json.dumps({"workflow": sweep.workflow, "grid": sweep.grid,
                                "fixed": sweep.fixed}))
    store = backend.store(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "ase_granular.cli", "sweep", str(spec),
                             "--store", str(store), "--workers", "2", "--quiet"],
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while len(read_results(store)) < 3:
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = read_results(store)
    assert 3 <= len(first) < 24
    records = run_sweep(sweep, store, client="serial", progress=False)
    lines = read_results(store)
    ids = [r["id"] for r in backend.raw_records(store)]
    assert len(ids) == len(set(ids)) == 24              # nothing computed twice, nothing lost
    assert lines[:len(first)] == first                  # the finished ones kept as they were
    assert len(records) == 24 and all(r["status"] == "ok" for r in records)
    # and the numbers are those of an uninterrupted serial run
    reference = figures(serial)
    for r in records:
        if r["id"] in reference:
            assert r["figures"] == reference[r["id"]]
    assert all(len(packing(store, r)) == 16 for r in records)


def test_sweep_file_round_trip(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('workflow = "shear"\n[grid]\nseed = [1, 2]\n[fixed]\nn = 16\n'
                    'max_strain = 0.02\nstrain_step = 0.01\n')
    sweep = Sweep.from_file(toml)
    assert sweep.workflow == "shear" and len(sweep.tasks()) == 2
    records = run_sweep(sweep, tmp_path / "out", client="serial", progress=False)
    assert all(r["status"] == "ok" for r in records), records
    assert all(r["figures"]["final_strain"] == pytest.approx(0.02) for r in records)
    with pytest.raises(ValueError, match="unknown parameters"):
        Sweep("jam", {"sed": [1]})
    with pytest.raises(ValueError, match="workflow must be one of"):
        Sweep("melt", {"seed": [1]})


# ---------------------------------------------------------------- the store (issue 13, item 4)
TINY = Sweep("jam", {"seed": [0, 1, 2, 3, 4]}, {"n": 8})


def test_a_torn_write_does_not_swallow_the_next_record(tmp_path, backend):
    store = backend.store(tmp_path)
    first = Sweep("jam", {"seed": [0, 1]}, {"n": 8})
    run_sweep(first, store, client="serial", progress=False)
    backend.tear(store, {"id": "0123456789abcdef", "status": "ok",
                         "params": {"n": 8, "seed": 2}})          # a run killed mid-write
    records = run_sweep(TINY, store, client="serial", progress=False)
    assert len(records) == 5 and all(r["status"] == "ok" for r in records)
    stored = read_results(store)
    assert sorted(r["id"] for r in stored) == sorted(t["id"] for t in TINY.tasks())
    assert len(backend.raw_records(store)) == 5             # each written once, none lost


def test_a_record_torn_just_before_its_newline_counts(tmp_path):
    store = STORES["jsonl"].store(tmp_path)
    run_sweep(TINY, store, client="serial", progress=False)
    path = store / "results.jsonl"
    path.write_bytes(path.read_bytes()[:-1])    # complete, so it counts
    assert len(read_results(store)) == 5
    more = Sweep("jam", {"seed": [0, 1, 2, 3, 4, 5]}, {"n": 8})
    assert len(run_sweep(more, store, client="serial", progress=False)) == 6
    assert len(read_results(store)) == len(STORES["jsonl"].raw_records(store)) == 6


JUNK = [b"42", b"null", b"{}", b"[]", b'"x"', b"true", b"NaN", b'{"id": 7, "status": "ok"}',
        b'{"status": "ok"}', b'{"id": "abc"}', b'{"id": "", "status": "ok"}', b"\xff\xfe\x80 not utf-8",
        b'{"id": "caf\xc3', b"[" * 100_000, b"", b"   ", b'{"id": "0123", "stat']


def test_junk_is_skipped_and_the_sweep_resumes(tmp_path, backend):
    store = backend.store(tmp_path)
    for junk in JUNK[:8]:
        backend.junk(store, junk)
    run_sweep(Sweep("jam", {"seed": [0, 1]}, {"n": 8}), store, client="serial", progress=False)
    for junk in JUNK[8:-1]:
        backend.junk(store, junk)
    backend.junk(store, JUNK[-1], end=b"")                  # the store ends torn
    before = read_results(store)
    assert [r["id"] for r in before] == [t["id"] for t in TINY.tasks()[:2]]
    records = run_sweep(TINY, store, client="serial", progress=False)
    assert len(records) == 5 and all(r["status"] == "ok" for r in records)
    assert records[:2] == before                            # not computed again
    assert len(backend.raw_records(store)) == 5


def test_duplicated_records_come_back_once_and_ok_wins(tmp_path, backend):
    store = backend.store(tmp_path)
    records = run_sweep(Sweep("jam", {"seed": [0, 1]}, {"n": 8}), store, client="serial",
                        progress=False)
    failed = dict(records[0], status="error", error="late duplicate")
    backend.rewrite(store, [records[0], records[1], records[0], records[1], records[1], failed])
    assert read_results(store) == records
    # a failure superseded by a later result: the result
    retried = dict(records[1], figures={"x": 1.0})
    backend.rewrite(store, [failed, records[1], retried])
    got = {r["id"]: r for r in read_results(store)}
    assert len(got) == len(read_results(store)) == 2
    assert got[records[0]["id"]]["status"] == "error"       # nothing better was recorded
    assert got[records[1]["id"]] == retried                 # the last of the ok ones


def test_nan_figures_are_recorded_as_null_in_strict_json(tmp_path, monkeypatch, backend):
    from ase_granular.sweep import tasks

    def jam_with_nan(task):
        figures, atoms = tasks._jam_task(task)
        return dict(figures, odd=float("nan"), big=float("inf")), atoms

    monkeypatch.setitem(tasks._WORKFLOW_FUNCTIONS, "jam", jam_with_nan)
    store = backend.store(tmp_path)
    records = run_sweep(Sweep("jam", {"seed": [0]}, {"n": 8}), store, client="serial",
                        progress=False)
    assert records[0]["status"] == "ok"
    assert records[0]["figures"]["odd"] is None and records[0]["figures"]["big"] is None
    (text,) = [t for t in backend.texts(store) if t]
    json.loads(text, parse_constant=lambda token: pytest.fail(f"non-JSON token {token}"))


# ---------------------------------------------------------------- claims: one run per task
RACE = """
import pathlib, sys, time
from ase_granular.sweep import Sweep, run_sweep, warm_up
warm_up()
store, me, other = sys.argv[1:]   # store: a folder or a database
pathlib.Path(me).touch()
while not pathlib.Path(other).exists():        # start together
    time.sleep(0.002)
sweep = Sweep("jam", {"seed": list(range(40))}, {"n": 8})
print(len(run_sweep(sweep, store, client="serial", progress=False)))
"""


def test_two_sweeps_on_one_store_run_each_task_once(tmp_path, backend):
    store = backend.store(tmp_path)
    flags = [tmp_path / "a", tmp_path / "b"]
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(store), str(me), str(other)],
                              stdout=subprocess.PIPE, text=True)
             for me, other in (flags, flags[::-1])]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    lines = backend.raw_records(store)
    ids = [r["id"] for r in lines]
    assert len(ids) == len(set(ids)) == 40                # each computed and recorded once
    assert all(r["status"] == "ok" for r in lines)
    assert sorted(int(o) for o in outs)[-1] == 40         # the last to finish sees them all
    assert [p.name for p in backend.claims(store).iterdir()] == [".lock"]   # all released


def _claim_file(claims, task, **owner):
    claims.mkdir(parents=True, exist_ok=True)
    path = claims / task["id"]
    path.write_text(json.dumps(dict({"host": socket.gethostname(), "time": time.time(),
                                     "token": "another run"}, **owner)))
    return path


def test_claims_of_live_runs_are_left_and_stale_ones_taken_over(tmp_path, backend):
    sweep = Sweep("jam", {"seed": [0, 1, 2, 3]}, {"n": 8})
    t = sweep.tasks()
    store, claims = backend.store(tmp_path), backend.claims(backend.store(tmp_path))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        _claim_file(claims, t[0], pid=alive.pid)                         # live: left to it
        _claim_file(claims, t[1], pid=dead.pid)                          # owner died: taken
        old = _claim_file(claims, t[2], pid=alive.pid)                   # no heartbeat: taken
        os.utime(old, (time.time() - 1000, time.time() - 1000))
        (claims / t[3]["id"]).write_bytes(b'{"pid": ')                   # torn: taken
        records = run_sweep(sweep, store, client="serial", progress=False)
        assert [r["id"] for r in records] == [task["id"] for task in t[1:]]
        assert all(r["status"] == "ok" for r in records)
        assert sorted(p.name for p in claims.iterdir()) == [".lock", t[0]["id"]]
        # the live run's claim is still its own (not removed by the other run)
        assert json.loads((claims / t[0]["id"]).read_text())["pid"] == alive.pid
    finally:
        alive.kill()
        alive.wait()
    # once its owner is gone, the next run takes it over
    records = run_sweep(sweep, store, client="serial", progress=False)
    assert len(records) == 4 and len(backend.raw_records(store)) == 4


# ---------------------------------------------------------------- per-task timeout
def hang_on_seed_1(task):
    """A jam task that hangs for seed 1 (module level: task processes import it by name)."""
    if task["seed"] == 1:
        time.sleep(600)
    from ase_granular.sweep.tasks import _jam_task
    return _jam_task(task)


HANGS = Sweep("jam", {"seed": [0, 1, 2]}, {"n": 8})


@pytest.fixture
def hanging(monkeypatch):
    from ase_granular.sweep import tasks
    monkeypatch.setitem(tasks._WORKFLOW_FUNCTIONS, "jam", hang_on_seed_1)


def check_one_timeout(records, timeout):
    status = {r["params"]["seed"]: r["status"] for r in records}
    assert status == {0: "ok", 1: "timeout", 2: "ok"}
    late = next(r for r in records if r["status"] == "timeout")
    assert f"longer than {timeout:g} s" in late["error"]
    assert timeout <= late["seconds"] < timeout + 5


def test_serial_a_task_past_its_timeout_is_stopped_and_the_rest_complete(tmp_path, hanging,
                                                                          backend):
    store = backend.store(tmp_path)
    start = time.monotonic()
    records = run_sweep(HANGS, store, client="serial", progress=False, timeout=1.0)
    assert time.monotonic() - start < 30
    check_one_timeout(records, 1.0)
    ok = [r for r in records if r["status"] == "ok"]
    assert all(packing(store, r).get_global_number_of_atoms() == 8 for r in ok)
    if backend.name == "jsonl":
        assert not list((store / "packings").glob("*.tmp*"))
    # not run again unless asked
    assert run_sweep(HANGS, store, client="serial", progress=False, timeout=1.0) == records


def test_dask_a_stuck_task_does_not_stall_the_worker(tmp_path, hanging):
    start = time.monotonic()
    records = run_sweep(HANGS, tmp_path, workers=1, progress=False, timeout=1.0)
    assert time.monotonic() - start < 60
    check_one_timeout(records, 1.0)      # on one worker: the tasks after it ran too


def test_timeout_is_validated_and_passed_on_by_the_cli(tmp_path, monkeypatch):
    for bad in (0, -1.0, float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match="timeout must be a positive number"):
            run_sweep(HANGS, tmp_path, client="serial", progress=False, timeout=bad)
    from ase_granular import cli, sweep
    seen = {}
    monkeypatch.setattr(sweep, "run_sweep", lambda *a, **k: seen.update(k) or [])
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"workflow": "jam", "grid": {"seed": [1]}}))
    assert cli.main(["sweep", str(spec), "--serial", "--timeout", "2.5", "--quiet"]) == 0
    assert seen["timeout"] == 2.5 and seen["client"] == "serial"
    with pytest.raises(SystemExit):
        cli.main(["sweep", str(spec), "--timeout", "-3"])


# ---------------------------------------------------------------- temporary packing files
def test_stale_temporary_files_are_removed_when_a_sweep_starts(tmp_path):
    sweep = Sweep("jam", {"seed": [0]}, {"n": 8})
    run_sweep(sweep, tmp_path, client="serial", progress=False)
    packings = tmp_path / "packings"
    (packing,) = packings.iterdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = socket.gethostname()
    stale = [f"{packing.name}.tmp{dead.pid}", f"{packing.name}.tmp{dead.pid}@{host}",
             f"0123456789abcdef.extxyz.tmp{dead.pid}@{host}", f"x.extxyz.tmp{os.getpid()}@elsewhere"]
    kept = [packing.name, f"x.extxyz.tmp{os.getpid()}@{host}",    # a live writer's
            f"y.extxyz.tmp{dead.pid}@elsewhere", "notes.txt"]     # another host's, recent
    for name in stale + kept[1:]:
        (packings / name).write_text("half a packing")
    old = time.time() - 2 * 3600
    os.utime(packings / stale[-1], (old, old))
    run_sweep(sweep, tmp_path, client="serial", progress=False)   # nothing to run: still cleans
    assert sorted(p.name for p in packings.iterdir()) == sorted(kept)


def test_a_failed_packing_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    from ase_granular.sweep import tasks

    def write_half(path, atoms):
        Path(path).write_text("3\n")
        raise OSError("disk full")

    monkeypatch.setattr(tasks, "write_packing", write_half)
    (record,) = run_sweep(Sweep("jam", {"seed": [0]}, {"n": 8}), tmp_path, client="serial",
                          progress=False)
    assert record["status"] == "error" and "disk full" in record["error"]
    assert list((tmp_path / "packings").iterdir()) == []


# ---------------------------------------------------------------- sweep parameters (item 11)
@pytest.mark.parametrize("grid, fixed, message", [
    ({"n": [16.5]}, {}, r"grid\['n'\] = 16.5 \(float\): n must be an integer, e.g. n = 16 or 17"),
    ({"seed": [1]}, {"n": True}, r"fixed\['n'\] = True \(bool\): n must be an integer .*bool"),
    ({"seed": [0, 2.0]}, {}, r"grid\['seed'\] = 2.0 \(float\): seed must be an integer, e.g. seed = 2"),
    ({"seed": ["3"]}, {}, r"grid\['seed'\] = '3' \(str\): seed must be an integer"),
    ({"pressure": [1e-3, float("nan")]}, {}, r"grid\['pressure'\] = nan: pressure must be a finite"),
    ({"seed": [0]}, {"alpha": float("inf")}, r"fixed\['alpha'\] = inf: alpha must be a finite"),
    ({"seed": [0]}, {"phi0": True}, r"fixed\['phi0'\] = True \(bool\): phi0 must be a finite real"),
    ({"seed": [0]}, {"ratio": "1.4"}, r"fixed\['ratio'\] = '1.4' \(str\): ratio must be a finite"),
    ({"seed": [0]}, {"seed": 1}, r"parameter 'seed' is in both grid and fixed: keep it in one"),
    ({"seed": [0, 1, 0]}, {}, r"grid\['seed'\] repeats 0"),
])
def test_bad_sweep_parameters_name_the_parameter_and_the_fix(grid, fixed, message):
    with pytest.raises(ValueError, match=message):
        Sweep("jam", grid, fixed)


def test_good_sweep_parameters_keep_their_ids_and_write_strict_json(tmp_path):
    import numpy as np
    sweep = Sweep("jam", {"seed": [np.int64(0), 1], "pressure": [np.float64(1e-2)]},
                  {"n": np.int32(8), "alpha": 2})
    tasks = sweep.tasks()
    assert [type(t["n"]) for t in tasks] == [int, int] and type(tasks[0]["alpha"]) is float
    same = Sweep("jam", {"seed": [0, 1], "pressure": [1e-2]}, {"n": 8, "alpha": 2})
    assert [t["id"] for t in tasks] == [t["id"] for t in same.tasks()]
    records = run_sweep(sweep, tmp_path, client="serial", progress=False)
    assert [r["status"] for r in records] == ["ok", "ok"]
    toml = tmp_path / "nan.toml"
    toml.write_text('workflow = "jam"\n[grid]\nseed = [1]\n[fixed]\npressure = nan\n')
    with pytest.raises(ValueError, match=r"fixed\['pressure'\] = nan"):
        Sweep.from_file(toml)


def test_a_dask_run_leaves_tasks_claimed_by_a_live_run(tmp_path, backend):
    sweep = Sweep("jam", {"seed": [0, 1]}, {"n": 8})
    store = backend.store(tmp_path)
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        claims = [_claim_file(backend.claims(store), t, pid=alive.pid) for t in sweep.tasks()]
        start = time.monotonic()
        assert run_sweep(sweep, store, workers=1, progress=False) == []
        assert time.monotonic() - start < 5            # no cluster started for nothing
        assert all(json.loads(c.read_text())["pid"] == alive.pid for c in claims)
        assert not backend.exists(store)
    finally:
        alive.kill()
        alive.wait()


def test_a_held_claim_is_kept_fresh_by_its_heartbeat(tmp_path):
    from ase_granular.sweep.claims import _Claims
    mine, theirs = _Claims(tmp_path, stale_after=0.4), _Claims(tmp_path, stale_after=0.4)
    try:
        assert mine.acquire("t") and not theirs.acquire("t")
        os.utime(tmp_path / "t", (time.time() - 10, time.time() - 10))   # as if long ago...
        time.sleep(0.3)                                                  # ...but it beats
        assert time.time() - (tmp_path / "t").stat().st_mtime < 0.3
        assert not theirs.acquire("t")
        mine._stop.set()                                                 # the heartbeat stops
        mine._heartbeat.join()
        time.sleep(0.5)
        assert theirs.acquire("t")                                       # silent: taken over
        mine.release("t")                                                # not mine any more
        assert json.loads((tmp_path / "t").read_text())["token"] == theirs.token
    finally:
        theirs.close()
        mine.close()
    assert not (tmp_path / "t").exists()


def test_a_claim_whose_release_a_ctrl_c_cut_short_is_removed_by_close(tmp_path):
    """A Ctrl-C while a task's claim is released (just after its record is written, when
    a user sees the record and presses Ctrl-C): before, the claim was forgotten before its
    file was removed, and an interrupted sweep left it in claims/."""
    from ase_granular.sweep.claims import _Claims
    claims = _Claims(tmp_path)
    assert claims.acquire("t")

    def interrupted(path):
        raise KeyboardInterrupt

    claims._owner = interrupted                    # the release is cut short before the unlink
    with pytest.raises(KeyboardInterrupt):
        claims.release("t")
    del claims._owner
    assert (tmp_path / "t").exists()
    claims.close()
    assert [p.name for p in tmp_path.iterdir()] == [".lock"]


def test_a_claim_whose_acquire_a_ctrl_c_cut_short_is_removed_by_close(tmp_path):
    """A Ctrl-C just after a claim's file is made (written, or still empty), before acquire
    returns; close() removes it, and leaves the claim of another run."""
    from ase_granular.sweep.claims import _Claims
    claims = _Claims(tmp_path)
    create = claims._create

    def made_then_interrupted(path):
        create(path)
        raise KeyboardInterrupt

    def made_empty_then_interrupted(path):
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL))
        raise KeyboardInterrupt

    for interrupted, written in ((made_then_interrupted, True),
                                 (made_empty_then_interrupted, False)):
        claims._create = interrupted
        with pytest.raises(KeyboardInterrupt):
            claims.acquire("t")
        del claims._create
        text = (tmp_path / "t").read_text()
        assert json.loads(text)["token"] == claims.token if written else text == ""
        claims.close()
        assert [p.name for p in tmp_path.iterdir()] == [".lock"]
    other = _Claims(tmp_path)
    assert other.acquire("u")
    claims._create = made_then_interrupted
    with pytest.raises(KeyboardInterrupt):
        claims.acquire("u")                        # "u" is not made: the other run has it
    del claims._create
    claims.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", "u"]
    other.close()


def test_a_ctrl_c_while_the_heartbeat_starts_leaves_close_clean(tmp_path, monkeypatch):
    """A Ctrl-C in the first acquire, as its heartbeat thread starts: close() raised
    RuntimeError (a thread joined before it started), a traceback after the interrupt."""
    import threading

    from ase_granular.sweep.claims import _Claims
    claims = _Claims(tmp_path, stale_after=0.4)

    def interrupted(thread):
        raise KeyboardInterrupt

    monkeypatch.setattr(threading.Thread, "start", interrupted)
    with pytest.raises(KeyboardInterrupt):
        claims.acquire("t")
    monkeypatch.undo()
    claims.close()
    assert [p.name for p in tmp_path.iterdir()] == [".lock"]
    assert claims.acquire("t") and claims._heartbeat.is_alive()    # and it starts again
    heartbeat = claims._heartbeat
    claims.close()
    assert not heartbeat.is_alive() and [p.name for p in tmp_path.iterdir()] == [".lock"]


# ---------------------------------------------------------------- a quiet shutdown
SHUTDOWN = """
import logging, sys
import dask.distributed
from dask.distributed import WorkerPlugin
from ase_granular.sweep import Sweep, run_sweep, running

class NoisyTeardown(WorkerPlugin):
    # stands for distributed's own shutdown noise (a heartbeat in flight while the
    # worker's connections close logs an ERROR with tracebacks; a race, rare)
    def teardown(self, worker):
        logging.getLogger("distributed.worker").error("noise while the worker closes")

class NoisyClient(dask.distributed.Client):     # the sweep's own client gets the plugin
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.register_plugin(NoisyTeardown())

def plain_close(client, cluster, finished):
    client.close()
    cluster.close()

if __name__ == "__main__":
    dask.distributed.Client = NoisyClient
    if sys.argv[2] == "plain":
        running._close_cluster = plain_close
    def levels():
        return {logger.name: logger.level for logger in running._distributed_loggers()}
    before = levels()
    records = run_sweep(Sweep("jam", {"seed": [0]}, {"n": 8}), sys.argv[1], workers=1,
                        progress=False)
    after = levels()
    print(len(records), records[0]["status"], all(after[k] == v for k, v in before.items()))
"""


@pytest.mark.parametrize("closing", ["package", "plain"])
def test_a_finished_sweep_prints_nothing_from_distributed_shutdown(tmp_path, closing):
    """What distributed's workers log while the sweep's own LocalCluster closes, after every
    task is recorded, does not reach the user, and this process's logging is as it was
    (running._close_cluster); with a plain close the noise is printed."""
    pytest.importorskip("dask.distributed")
    script = tmp_path / "shutdown.py"
    script.write_text(SHUTDOWN)
    done = subprocess.run([sys.executable, str(script), str(tmp_path / "store"), closing],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "ok", "True"], done.stdout
    noisy = "noise while the worker closes" in done.stderr
    assert noisy == (closing == "plain"), done.stderr
    if closing == "package":
        assert "ERROR" not in done.stderr and "Traceback" not in done.stderr, done.stderr
