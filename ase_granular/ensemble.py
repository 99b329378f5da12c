"""Ensembles of packings and shear runs, on Dask (optional: ``pip install ase-granular[distributed]``).

A :class:`Sweep` is a workflow and a grid of parameters; each point of the grid
is one task (one packing, one shear run, or the moduli of one packing).
:func:`run_sweep` runs the tasks on a ``dask.distributed.Client`` (a
``LocalCluster`` with one worker process per core when none is given, or any
scheduler: ``Client("tcp://...")``, dask-jobqueue on SLURM/PBS) and appends one
JSON line per finished task to ``<store>/results.jsonl`` as it finishes, with
the packing written to ``<store>/packings/<task id>.extxyz``.  Running the
same sweep on the same store again computes only the tasks not yet recorded,
so an interrupted sweep resumes where it stopped.  A task that raises is
recorded with its error and the others go on.

Tasks are identified by their parameters (a hash), and each task's random
seed is its ``seed`` parameter: the same sweep gives the same numbers, on any
number of workers.

Several runs may share one store at once: each task is claimed before it runs,
so it is computed and recorded once.  ``run_sweep(..., timeout=seconds)`` stops
a task that runs longer and records it as a timeout.  What the store promises
is in :class:`JsonlStore`.
"""
import contextlib
import fcntl
import hashlib
import itertools
import json
import math
import numbers
import os
import pickle
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .io import write_packing
from .progress import ProgressBar

WORKFLOWS = ("jam", "shear", "moduli")
RESULTS = "results.jsonl"
CLAIM_STALE_AFTER = 120.0   # seconds without a heartbeat after which a claim is stale
_HOST = socket.gethostname()


@dataclass
class Sweep:
    """A workflow and the grid of its parameters.

    ``grid`` maps parameter names to lists of values (their Cartesian product
    is the set of tasks); ``fixed`` holds parameters common to all tasks.
    Parameters (defaults in :data:`DEFAULTS`): ``n`` (discs), ``alpha``,
    ``pressure`` (target 2D pressure), ``seed``, ``phi0`` (initial packing
    fraction), ``ratio``; for ``shear`` also ``max_strain`` and ``strain_step``.
    ``n`` and ``seed`` must be integers, the others finite numbers (a bool is
    neither); a parameter is in ``grid`` or in ``fixed``, not both; a
    ValueError names the parameter and the fix.
    """

    workflow: str
    grid: dict
    fixed: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.workflow not in WORKFLOWS:
            raise ValueError(f"workflow must be one of {WORKFLOWS}, got {self.workflow!r}")
        for what, value in (("grid", self.grid), ("fixed", self.fixed)):
            if not isinstance(value, dict):
                raise ValueError(f"{what} must be a dict of parameters, got {type(value).__name__}")
        for name, values in self.grid.items():
            if not isinstance(values, (list, tuple)) or not values:
                raise ValueError(f"grid[{name!r}] must be a non-empty list")
        unknown = (set(self.grid) | set(self.fixed)) - set(DEFAULTS)
        if unknown:
            raise ValueError(f"unknown parameters: {sorted(unknown)}")
        both = sorted(set(self.grid) & set(self.fixed))
        if both:
            raise ValueError(f"parameter {both[0]!r} is in both grid and fixed: keep it in one "
                             f"(grid to sweep over a list of values, fixed for one value)")
        self.grid = {name: [_check_parameter(name, v, f"grid[{name!r}]") for v in values]
                     for name, values in self.grid.items()}
        self.fixed = {name: _check_parameter(name, v, f"fixed[{name!r}]")
                      for name, v in self.fixed.items()}
        for name, values in self.grid.items():
            repeated = [v for i, v in enumerate(values) if v in values[:i]]
            if repeated:
                raise ValueError(f"grid[{name!r}] repeats {repeated[0]!r}: each value once")

    @classmethod
    def from_file(cls, path):
        """Read a sweep from TOML (``workflow = "jam"``, ``[grid]``, ``[fixed]``) or JSON."""
        path = Path(path)
        if path.suffix == ".toml":
            import tomllib
            with open(path, "rb") as f:
                data = tomllib.load(f)
        else:
            data = json.loads(path.read_text())
        return cls(data["workflow"], dict(data.get("grid", {})), dict(data.get("fixed", {})))

    def tasks(self):
        """The tasks, in grid order: dicts of all parameters plus ``id``."""
        names = list(self.grid)
        out = []
        for values in itertools.product(*(self.grid[n] for n in names)):
            params = dict(DEFAULTS, **self.fixed, **dict(zip(names, values)))
            params["workflow"] = self.workflow
            out.append(dict(params, id=task_id(params)))
        return out


DEFAULTS = {"n": 64, "alpha": 2.0, "pressure": 1e-3, "seed": 0, "phi0": 0.85, "ratio": 1.4,
            "max_strain": 0.1, "strain_step": 1e-2}


INTEGER_PARAMETERS = ("n", "seed")   # the others are real numbers


def _check_parameter(name, value, where):
    """``value`` as a Python int or float, or a ValueError naming ``where`` and the fix.

    ``n`` and ``seed`` must be integers, the others finite real numbers; a bool
    is neither (``n = True`` must not run as n = 1).  Python ints and floats
    are kept as given (so task ids do not change); numpy scalars become Python ones.
    """
    integer = name in INTEGER_PARAMETERS
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real)
            or (integer and not isinstance(value, numbers.Integral))):
        if integer:
            fix = "an integer"
            if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) \
                    and math.isfinite(value):
                near = sorted({math.floor(value), math.ceil(value)})
                fix += f", e.g. {name} = {' or '.join(map(str, near))}"
        else:
            fix = "a finite real number"
        if isinstance(value, (bool, np.bool_)):
            fix += " (a bool is not a number here)"
        raise ValueError(f"{where} = {value!r} ({type(value).__name__}): {name} must be {fix}")
    if isinstance(value, numbers.Integral):
        return int(value)
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{where} = {value!r}: {name} must be a finite number, not NaN or "
                         f"infinite")
    return value


def task_id(params):
    """A stable name for a task: a hash of its parameters (order-independent)."""
    text = json.dumps(params, sort_keys=True, default=float)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- one task
def run_task(task, store):
    """Run one task in this process and return its record (never raises: errors are recorded)."""
    return _run(_WORKFLOW_FUNCTIONS[task["workflow"]], task, store)


def _run(function, task, store):
    start = time.perf_counter()
    record = {"id": task["id"], "params": {k: v for k, v in task.items() if k != "id"}}
    try:
        figures, atoms = function(task)
        packing = Path(store) / "packings" / f"{task['id']}.extxyz"
        _write_atomically(packing, lambda path: write_packing(path, atoms))
        record.update(status="ok", figures=_json_safe(figures), packing=str(packing))
    except Exception as error:  # a failed task must not stop the sweep
        record.update(status="error", error=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(limit=5))
    record["seconds"] = time.perf_counter() - start
    return record


def _jammed(task):
    from .calculator import GranularCalculator
    from .jamming import jam
    from .packing import random_packing
    atoms = random_packing(int(task["n"]), float(task["phi0"]), ratio=float(task["ratio"]),
                           seed=int(task["seed"]))
    atoms.calc = GranularCalculator(alpha=float(task["alpha"]))
    summary = jam(atoms, float(task["pressure"]))
    return _plain(summary), atoms


def _jam_task(task):
    return _jammed(task)


def _shear_task(task):
    from .shear import quasistatic_shear
    figures, atoms = _jammed(task)
    records = quasistatic_shear(atoms, float(task["max_strain"]), float(task["strain_step"]),
                                progress=False)
    stress = np.array([r["shear_stress"] for r in records])
    figures.update(
        mean_shear_stress=float(stress[len(stress) // 2:].mean()),
        max_shear_stress=float(stress.max()),
        contact_changes=int(sum(r["contacts_made"] + r["contacts_broken"] for r in records)),
        stress_drops=int(np.count_nonzero(np.diff(stress) < 0)),
        final_strain=float(records[-1]["strain"]))
    return figures, atoms


def _moduli_task(task):
    from .elasticity import elastic_constants
    figures, atoms = _jammed(task)
    moduli = elastic_constants(atoms)
    figures.update(shear_modulus=float(moduli.shear_modulus),
                   bulk_modulus=float(moduli.bulk_modulus))
    return figures, atoms


_WORKFLOW_FUNCTIONS = {"jam": _jam_task, "shear": _shear_task, "moduli": _moduli_task}


def _plain(summary):
    """Keep the JSON-able scalars of a summary dict."""
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in summary.items()
            if isinstance(v, (int, float, np.generic))}


def _json_safe(value):
    """``value`` with numpy scalars made Python ones and non-finite floats made None
    (the store writes strict JSON: a figure that is NaN or infinite is recorded as null)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_TEMP_NAME = re.compile(r".+\.tmp(?P<pid>\d+)(?:@(?P<host>.+))?")


def _write_atomically(path, write):
    """``write(temporary path)``, then rename it to ``path``; the temporary file is
    named after the writer (``<name>.tmp<pid>@<host>``) and removed if the write fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}@{_HOST}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


TEMP_STALE_AFTER = 3600.0   # seconds after which any temporary packing file is stale


def _remove_stale_temp_files(folder):
    """Remove the temporary packing files left by writers that died: a process of
    this host that no longer exists, or any host's file older than
    :data:`TEMP_STALE_AFTER` (a write takes milliseconds).  Files named in the
    old way (``.tmp<pid>``, no host) are taken to be this host's."""
    now = time.time()

    def stale(host, pid, path):
        if host == _HOST and pid != os.getpid() and not _pid_alive(pid):
            return True
        try:
            return now - os.stat(path).st_mtime > TEMP_STALE_AFTER
        except FileNotFoundError:
            return False

    return _remove_temp_files(folder, stale)


def _remove_temp_files(folder, dead):
    """Remove the temporary packing files in ``folder`` whose writer ``dead(host, pid, path)``
    says is gone; their names."""
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return []
    removed = []
    for name in names:
        match = _TEMP_NAME.fullmatch(name)
        path = os.path.join(folder, name)
        if match and dead(match["host"] or _HOST, int(match["pid"]), path):
            try:
                os.unlink(path)
                removed.append(name)
            except FileNotFoundError:
                pass
    return removed


# ---------------------------------------------------------------- tasks that can be stopped
_STARTUP_LIMIT = 600.0   # seconds a task process may take to start or to load a workflow


class _TaskProcess:
    """A child Python process that runs tasks one at a time, and is killed (and
    replaced) when a task outlives its deadline.

    A ``subprocess`` rather than ``multiprocessing``: Dask's worker processes
    are daemonic and may not have multiprocessing children, and a fresh
    interpreter inherits no threads or locks of its parent.  It talks to its
    parent over two pipes (length-prefixed pickles).  Its start-up (imports and
    loading the compiled kernels) and the loading of a workflow function's code
    are not counted against a task's time: the deadline starts when the task
    is handed over.  The workflow function is sent by reference (as pickle
    does), so it must be importable in the child, which gets the parent's
    ``sys.path``.  The child dies with its parent.
    """

    def __init__(self):
        self._proc = None
        self._functions = {}

    def run(self, function, task, store, timeout):
        """The record of ``task``: its own, or a "timeout" or "error" one."""
        try:
            if self._proc is None:
                self._start()
            key = self._functions.get(function)
            if key is None:
                key = len(self._functions)
                reply = self._ask(("load", key, pickle.dumps(function)),
                                  time.monotonic() + _STARTUP_LIMIT)
                if reply != "loaded":
                    return _failed_record(task, "error", reply, 0.0)
                self._functions[function] = key
        except (pickle.PicklingError, AttributeError, TypeError) as error:
            return _failed_record(task, "error", "the workflow cannot be sent to a task process: "
                                  f"{type(error).__name__}: {error}", 0.0)
        except (EOFError, TimeoutError):
            code = self._kill(store)
            return _failed_record(task, "error", "the task process died or hung while starting "
                                  f"or loading the workflow (exit code {code})", 0.0)
        start = time.perf_counter()
        try:
            return self._ask(("run", key, task, store), time.monotonic() + timeout)
        except TimeoutError:
            self._kill(store)
            return _failed_record(task, "timeout", f"TimeoutError: the task took longer than "
                                  f"{timeout:g} s and was stopped", time.perf_counter() - start)
        except EOFError:
            code = self._kill(store)
            return _failed_record(task, "error", f"the task process died (exit code {code})",
                                  time.perf_counter() - start)

    def close(self):
        if self._proc is not None:
            self._kill(None)

    def _start(self):
        task_r, task_w = os.pipe()
        result_r, result_w = os.pipe()
        code = (f"import sys; sys.path[:] = {list(sys.path)!r}; "
                f"from ase_granular.ensemble import _serve; "
                f"_serve({task_r}, {result_w}, {os.getpid()})")
        try:
            self._proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                                          pass_fds=(task_r, result_w))
        except BaseException:
            os.close(task_w)
            os.close(result_r)
            raise
        finally:
            os.close(task_r)
            os.close(result_w)
        self._to, self._from = task_w, result_r
        self._functions = {}
        if _receive(self._from, time.monotonic() + _STARTUP_LIMIT) != "ready":
            raise EOFError

    def _ask(self, message, deadline):
        try:
            _send(self._to, message)
        except (BrokenPipeError, ConnectionResetError):
            raise EOFError from None
        return _receive(self._from, deadline)

    def _kill(self, store):
        """Kill the process (and remove what it was writing); its exit code."""
        proc, self._proc = self._proc, None
        os.close(self._to)
        os.close(self._from)
        self._functions = {}
        if proc.poll() is None:
            proc.kill()
        code = proc.wait()
        if store is not None:
            _remove_temp_files(Path(store) / "packings",
                               lambda host, pid, path: pid == proc.pid and host == _HOST)
        return code


def _send(fd, message):
    data = pickle.dumps(message)
    data = struct.pack(">Q", len(data)) + data
    while data:
        data = data[os.write(fd, data):]


def _receive(fd, deadline):
    """The next message on ``fd``: TimeoutError past ``deadline``, EOFError if the writer is gone."""
    size, = struct.unpack(">Q", _read_exactly(fd, 8, deadline))
    return pickle.loads(_read_exactly(fd, size, deadline))


def _read_exactly(fd, size, deadline):
    poller = select.poll()
    poller.register(fd, select.POLLIN)
    chunks = []
    while size:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not poller.poll(math.ceil(left * 1000)):
                raise TimeoutError
        chunk = os.read(fd, min(size, 1 << 20))
        if not chunk:
            raise EOFError
        chunks.append(chunk)
        size -= len(chunk)
    return b"".join(chunks)


def _serve(task_fd, result_fd, parent):
    """The loop of a task process (see :class:`_TaskProcess`)."""
    _die_with(parent)
    try:
        warm_up()
    except Exception:   # pragma: no cover - each task then reports its own error
        pass
    functions = {}
    _send(result_fd, "ready")
    while True:
        try:
            message = _receive(task_fd, None)
        except EOFError:
            return
        if message[0] == "load":
            _, key, blob = message
            try:
                functions[key] = pickle.loads(blob)
                reply = "loaded"
            except Exception as error:
                reply = f"cannot load the workflow in a task process: {type(error).__name__}: {error}"
        else:
            _, key, task, store = message
            reply = _run(functions[key], task, store)
        _send(result_fd, reply)


def _die_with(parent):
    """End this process when ``parent`` ends (Linux: at once, by the kernel; else within 0.5 s)."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


_LOCAL = threading.local()   # one task process per thread of a Dask worker


def _run_remote(function, task, store, timeout):
    """Run one task where Dask put it: in the worker (no timeout), or in a task process."""
    if timeout is None:
        return _run(function, task, store)
    runner = getattr(_LOCAL, "runner", None)
    if runner is None:
        runner = _LOCAL.runner = _TaskProcess()
    return runner.run(function, task, store, timeout)


# ---------------------------------------------------------------- the store
def _parse_record(line):
    """The record on one line (bytes), or None if the line is not a record."""
    try:
        value = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    return value if _is_record(value) else None


def _is_record(value):
    return (isinstance(value, dict) and isinstance(value.get("id"), str) and value["id"] != ""
            and isinstance(value.get("status"), str))


def _encode_record(record):
    """One line of strict JSON (no NaN or Infinity tokens), newline-terminated."""
    if not _is_record(record):
        raise ValueError(f"not a record (a dict with a string id and status): {record!r:.200}")
    return (json.dumps(record, allow_nan=False) + "\n").encode("ascii")


def _merge_record(records, record):
    """Merge ``record`` into ``records`` (a dict id -> record, in order of first appearance).

    One record per task id: an "ok" record is kept over a later record that is
    not ok, and otherwise the last one written wins.  Why: a sweep re-runs a
    task only when its record is not ok (``retry_failed``, or a timeout), so a
    later ok record supersedes an earlier failure, and a later record of the
    same kind is a deliberate re-run; a failure written after a result can only
    come from a duplicated line or a race, and must not hide the computed result.
    """
    old = records.get(record["id"])
    if old is None or record["status"] == "ok" or old["status"] != "ok":
        records[record["id"]] = record


class JsonlStore:
    """The records of a sweep in ``<root>/results.jsonl``, one JSON line each,
    and the claims of the runs on it in ``<root>/claims/``.

    What the store promises (a later store on another backend, e.g. an ASE
    database, keeps the same promises through the same methods: ``append``,
    ``records``, ``claim``, ``release``, ``close``; it can reuse
    :func:`_parse_record`, :func:`_merge_record` and :class:`_Claims`):

    1. :meth:`append` returns once the record is on disk (fsync); every later
       read returns it, once (unless the file is cut or edited by hand).
    2. Appends from any number of processes never interleave: each record is
       one ``os.write`` of one line on an ``O_APPEND`` descriptor, under an
       exclusive ``fcntl.flock`` of the file.  Only strict JSON is written (no
       NaN or Infinity tokens).
    3. A torn line (a writer killed mid-write) is never glued to a good one:
       under the lock, an append that finds the file not ending in a newline
       writes one first, so the torn piece stays a line of its own.
    4. Reading never raises on the content: the file is read as bytes and
       decoded line by line; a line that is not UTF-8, not JSON, or JSON that
       is not a record (a dict with a non-empty string ``id`` and a string
       ``status``) is skipped.  A last line complete but for its newline counts.
    5. One record per task id (see :func:`_merge_record`).
    6. Each task is run by one run at a time (see :class:`_Claims`).

    :meth:`records` reads incrementally: only the bytes appended since its last
    read.  It notices a file that was replaced, or cut below the point it had
    read (or changed just before it), and then reads it all again; a file cut
    and then grown back past that point between two reads can escape it, which
    appends alone never do.  :func:`read_results` always reads the whole file.
    Locks are ``flock``: on a network file system they hold only if it
    supports them (NFSv4, Lustre with ``flock`` mounts).
    """

    def __init__(self, root, *, stale_after=CLAIM_STALE_AFTER):
        self.root = Path(root)
        self.path = self.root / RESULTS
        self.claims = _Claims(self.root / "claims", stale_after)
        self._forget()

    def claim(self, task_id):
        """Claim a task for this run (False if a live other run has it); see :class:`_Claims`."""
        return self.claims.acquire(task_id)

    def release(self, task_id):
        self.claims.release(task_id)

    def close(self):
        """Release this run's claims."""
        self.claims.close()

    def _forget(self):
        self._records = {}
        self._offset = 0       # bytes consumed: up to and including the last newline read
        self._mark = b""       # the bytes just before the offset, to detect a rewrite
        self._inode = None

    def append(self, record):
        """Append one record, durably, never glued to a torn line (see the promises above)."""
        line = _encode_record(record)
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

    def records(self):
        """All records, one per task id (a dict id -> record, in order of first appearance)."""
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


def _read_from(fd, offset, size):
    chunks = []
    while offset < size:
        chunk = os.pread(fd, min(size - offset, 1 << 24), offset)
        if not chunk:
            break
        chunks.append(chunk)
        offset += len(chunk)
    return b"".join(chunks)


# ---------------------------------------------------------------- claims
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
    """

    def __init__(self, folder, stale_after=CLAIM_STALE_AFTER):
        self.folder = Path(folder)
        self.stale_after = float(stale_after)
        self.token = uuid.uuid4().hex
        self._held = set()
        self._stop = threading.Event()
        self._heartbeat = None

    @contextlib.contextmanager
    def _locked(self):
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def acquire(self, name):
        """Claim ``name``; False if a live other run holds it."""
        path = self.folder / name
        with self._locked():
            if not self._create(path):
                owner = self._owner(path)
                if owner is None or owner.get("token") != self.token:
                    if not self._is_stale(path, owner):
                        return False
                    path.unlink(missing_ok=True)
                    if not self._create(path):
                        return False
        self._held.add(name)
        if self._heartbeat is None:
            self._heartbeat = threading.Thread(target=self._beat, daemon=True,
                                               name="ase-granular claims heartbeat")
            self._heartbeat.start()
        return True

    def release(self, name):
        """Give up the claim on ``name`` (if it is still this run's)."""
        self._held.discard(name)
        path = self.folder / name
        with self._locked():
            owner = self._owner(path)
            if owner is not None and owner.get("token") == self.token:
                path.unlink(missing_ok=True)

    def close(self):
        """Release every claim still held, and stop the heartbeat."""
        for name in list(self._held):
            self.release(name)
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join()
            self._heartbeat = None
        self._stop.clear()

    def _create(self, path):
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

    def _beat(self):
        while not self._stop.wait(self.stale_after / 4):
            for name in list(self._held):
                try:
                    os.utime(self.folder / name)
                except OSError:
                    pass


def read_results(store):
    """The records in ``<store>/results.jsonl``, one per task id, in order of first appearance.

    Lines that are not records (torn by a kill, junk, not UTF-8) are skipped;
    of several records of one task, an ok one is kept over one that is not, and
    otherwise the last one (see :func:`_merge_record`).
    """
    return list(JsonlStore(store).records().values())


# ---------------------------------------------------------------- running
def run_sweep(sweep, store, *, client=None, workers=None, retry_failed=False, progress=True,
              timeout=None):
    """Run the tasks of ``sweep`` not yet in ``store``; return all its records.

    ``client``: a ``dask.distributed.Client``, the string ``"serial"`` (run in
    this process, no Dask), or None (a LocalCluster of ``workers`` processes,
    one thread each; default one per core).  Finished tasks are appended to
    ``<store>/results.jsonl`` as they finish.  ``retry_failed`` runs again the
    tasks whose record is not ok (an error or a timeout).

    ``timeout``: seconds a task may run (None: no limit).  A task past it is
    stopped and recorded with status "timeout", and the sweep goes on.  With a
    timeout each task runs in a child process (:class:`_TaskProcess`, started
    once and replaced only when a task is stopped): in this process's child
    for a serial run, and in a child of the Dask worker otherwise, so a stuck
    task never holds a worker.  Without one, tasks run in this process
    (serial) or in the workers' own processes, as before.

    Several runs may share a store at once (processes, hosts on a shared file
    system): each task is claimed before it runs (``<store>/claims/<id>``), a
    task claimed by a live other run is left to it, and a claim is released
    once the task's record is written; see :class:`_Claims` for when a claim of
    a dead run is taken over.  A serial run claims one task at a time, so two
    serial runs share the work; a Dask run claims all its tasks before it
    submits them.  The records returned are those in the store at the end, of
    this run and of others.

    A packing is written to a temporary file (``<id>.extxyz.tmp<pid>@<host>``)
    and renamed; the temporary file is removed if the write fails, and those
    of writers that died are removed when a sweep starts (see
    :func:`_remove_stale_temp_files`).
    """
    timeout = _check_timeout(timeout)
    results = JsonlStore(store)
    results.root.mkdir(parents=True, exist_ok=True)
    _remove_stale_temp_files(results.root / "packings")
    tasks = sweep.tasks()

    def settled(record):
        return record is not None and (record["status"] == "ok" or not retry_failed)

    recorded = results.records()
    todo = [t for t in tasks if not settled(recorded.get(t["id"]))]
    bar = ProgressBar(len(todo), label=f"sweep {sweep.workflow}", enabled=progress)
    try:
        if client == "serial":
            _run_serial(todo, results, timeout, settled, bar)
        elif todo:
            _run_on_dask(todo, results, client, workers, timeout, settled, bar)
    finally:
        bar.close()
        results.close()
    recorded = JsonlStore(results.root).records()    # a fresh, full read
    return [recorded[t["id"]] for t in tasks if t["id"] in recorded]


def _check_timeout(timeout):
    if timeout is None:
        return None
    if (isinstance(timeout, (bool, np.bool_)) or not isinstance(timeout, numbers.Real)
            or not math.isfinite(timeout) or timeout <= 0):
        raise ValueError(f"timeout must be a positive number of seconds or None, got {timeout!r}")
    return float(timeout)


def _run_serial(todo, results, timeout, settled, bar):
    runner = _TaskProcess() if timeout is not None else None
    try:
        for task in todo:
            if not _claim(results, task, settled):
                bar.update(1, f"elsewhere {task['id'][:8]}")
                continue
            try:
                function = _WORKFLOW_FUNCTIONS[task["workflow"]]
                if runner is None:
                    record = _run(function, task, str(results.root))
                else:
                    record = runner.run(function, task, str(results.root), timeout)
                results.append(record)
            finally:
                results.release(task["id"])
            bar.update(1, f"{record['status']} {task['id'][:8]}")
    finally:
        if runner is not None:
            runner.close()


def _claim(results, task, settled):
    """Claim ``task`` if no other run has it and no record settles it since the run began."""
    if not results.claim(task["id"]):
        return False
    if settled(results.records().get(task["id"])):   # another run finished it meanwhile
        results.release(task["id"])
        return False
    return True


def _run_on_dask(todo, results, client, workers, timeout, settled, bar):
    from dask.distributed import Client, LocalCluster, as_completed
    claimed = [t for t in todo if _claim(results, t, settled)]
    bar.update(len(todo) - len(claimed), "the rest claimed elsewhere or done")
    todo = claimed
    if not todo:
        return
    owned = None
    if client is None:
        owned = LocalCluster(n_workers=workers or os.cpu_count(), threads_per_worker=1,
                             processes=True, dashboard_address=None)
        client = Client(owned)
    futures = {}
    try:
        client.run(warm_up)   # compile (or load the cache of) the kernels once per worker
        # A timeout is kept where the task runs (a task process in the worker, see
        # _run_remote): cancelling a Dask future cannot stop a running thread.
        futures = {client.submit(_run_remote, _WORKFLOW_FUNCTIONS[task["workflow"]], task,
                                 str(results.root), timeout, key=f"task-{task['id']}",
                                 pure=False): task for task in todo}
        for future in as_completed(futures):
            task = futures[future]
            try:
                record = future.result()
            except Exception as error:   # e.g. the worker died: record it, go on
                record = _failed_record(task, "error", f"{type(error).__name__}: {error}", None)
            results.append(record)
            results.release(task["id"])
            bar.update(1, f"{record['status']} {task['id'][:8]}")
    finally:
        if futures and owned is None:
            client.cancel(list(futures))
        if owned is not None:
            client.close()
            owned.close()


def _failed_record(task, status, error, seconds):
    return {"id": task["id"], "params": {k: v for k, v in task.items() if k != "id"},
            "status": status, "error": error, "seconds": seconds}


def warm_up():
    """Load the compiled kernels in this process (a small evaluation and FIRE run)."""
    from .calculator import GranularCalculator
    from .optimize import FIRE
    from .packing import random_packing
    atoms = random_packing(8, 0.9, seed=0)
    atoms.calc = GranularCalculator()
    atoms.get_stresses()
    FIRE(atoms, logfile=None).run(fmax=1e-6, steps=10)
    FIRE(atoms, logfile=None, pressure=1e-2).run(fmax=1e-6, steps=10)
    return True
