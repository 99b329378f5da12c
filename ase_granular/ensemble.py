"""Ensembles of packings and shear runs, on Dask (optional: ``pip install ase-granular[distributed]``).

A :class:`Sweep` is a workflow and a grid of parameters; each point of the grid
is one task (one packing, one shear run, or the moduli of one packing).
:func:`run_sweep` runs the tasks on a ``dask.distributed.Client`` (a
``LocalCluster`` with one worker process per core when none is given, or any
scheduler: ``Client("tcp://...")``, dask-jobqueue on SLURM/PBS) and records each
task in a store as it finishes.  Running the same sweep on the same store again
computes only the tasks not yet recorded, so an interrupted sweep resumes
where it stopped.  A task that raises is recorded with its error and the
others go on.

Two stores, one protocol (:class:`ResultsStore`), chosen by the name given
(:func:`open_store`):

- a folder (the default): :class:`JsonlStore`, one JSON line per task in
  ``<folder>/results.jsonl`` and the packing in
  ``<folder>/packings/<task id>.extxyz``;
- a name ending in ``.db`` (or a database server URL): :class:`DbStore`, one
  row per task of an ASE database (:mod:`ase.db`), the packing as the row's
  atoms, parameters and figures as key-value pairs, browsable with ``ase db``.

Tasks are identified by their parameters (a hash), and each task's random
seed is its ``seed`` parameter: the same sweep gives the same numbers, on any
number of workers.

Several runs may share one store at once: each task is claimed before it runs,
so it is computed and recorded once.  ``run_sweep(..., timeout=seconds)`` stops
a task that runs longer and records it as a timeout.  What a store promises
is in :class:`ResultsStore`.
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
import typing
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .interrupts import sigint_deferred, sigint_ignored
from .io import json_safe, read_packing, write_packing
from .progress import ProgressBar

RESULTS = "results.jsonl"
CLAIM_STALE_AFTER = 120.0   # seconds without a heartbeat after which a claim is stale
_HOST = socket.gethostname()


@dataclass(frozen=True)
class Parameter:
    """A parameter of sweep tasks: its default and what it means."""

    default: typing.Union[int, float]
    meaning: str


#: The parameters of sweep tasks.  Every task carries them all (a task's id is
#: the hash of all of them, so ids do not depend on which a workflow reads).
PARAMETERS = {
    "n": Parameter(64, "discs"),
    "alpha": Parameter(2.0, "contact exponent (2 harmonic, 2.5 Hertz)"),
    "pressure": Parameter(1e-3, "target 2D pressure"),
    "seed": Parameter(0, "random seed of the initial packing"),
    "phi0": Parameter(0.85, "packing fraction of the initial random packing"),
    "ratio": Parameter(1.4, "radius ratio of the bidisperse discs"),
    "max_strain": Parameter(0.1, "final simple-shear strain"),
    "strain_step": Parameter(1e-2, "strain increment"),
}
DEFAULTS = {name: parameter.default for name, parameter in PARAMETERS.items()}
INTEGER_PARAMETERS = ("n", "seed")   # the others are real numbers
_JAM_PARAMETERS = ("n", "alpha", "pressure", "seed", "phi0", "ratio")


@dataclass(frozen=True)
class Workflow:
    """A kind of sweep task: what it computes and the parameters it reads
    (its code: ``_WORKFLOW_FUNCTIONS[name]``, a function of the task dict)."""

    summary: str
    parameters: tuple


#: The workflows a sweep can run, by name (a sweep file's ``workflow``).
WORKFLOWS = {
    "jam": Workflow("a random packing jammed to the target pressure (jamming.jam)",
                    _JAM_PARAMETERS),
    "shear": Workflow("jam, then quasistatic shear to max_strain in steps of strain_step "
                      "(shear.quasistatic_shear)",
                      _JAM_PARAMETERS + ("max_strain", "strain_step")),
    "moduli": Workflow("jam, then the elastic constants (elasticity.elastic_constants)",
                       _JAM_PARAMETERS),
}
SWEEP_FILE_KEYS = ("workflow", "grid", "fixed")


def describe_workflows():
    """The workflows and their parameters with defaults, as text (for ``sweep --help``)."""
    lines = []
    for name, workflow in WORKFLOWS.items():
        lines.append(f"{name}: {workflow.summary}")
        for parameter in workflow.parameters:
            lines.append(f"    {parameter} = {PARAMETERS[parameter].default!r}  "
                         f"({PARAMETERS[parameter].meaning})")
    return "\n".join(lines)


@dataclass
class Sweep:
    """A workflow and the grid of its parameters.

    ``workflow`` is one of :data:`WORKFLOWS`; ``grid`` maps parameter names
    to lists of values (their Cartesian product is the set of tasks);
    ``fixed`` holds parameters common to all tasks.  Parameters and defaults:
    :data:`PARAMETERS` (``n`` discs, ``alpha``, ``pressure`` the target 2D
    pressure, ``seed``, ``phi0`` the initial packing fraction, ``ratio``; for
    ``shear`` also ``max_strain`` and ``strain_step``); a parameter that the
    workflow does not read is refused.  ``n`` and ``seed`` must be integers,
    the others finite numbers (a bool is neither); a parameter is in ``grid``
    or in ``fixed``, not both; a ValueError names the parameter and the fix.
    """

    workflow: str
    grid: dict
    fixed: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.workflow, str) or self.workflow not in WORKFLOWS:
            raise ValueError(f"workflow must be one of {tuple(WORKFLOWS)}, got {self.workflow!r}")
        for what, value in (("grid", self.grid), ("fixed", self.fixed)):
            if not isinstance(value, dict):
                raise ValueError(f"{what} must be a table (dict) of parameters, got "
                                 f"{type(value).__name__}")
        for name, values in self.grid.items():
            if not isinstance(values, (list, tuple)) or not values:
                raise ValueError(f"grid[{name!r}] must be a non-empty list of values, got "
                                 f"{values!r}")
        allowed = WORKFLOWS[self.workflow].parameters
        unknown = [name for name in [*self.grid, *self.fixed] if name not in allowed]
        if unknown:
            raise ValueError(f"unknown parameters: {sorted(unknown)}: workflow "
                             f"{self.workflow!r} takes {', '.join(allowed)}")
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
        """Read a sweep from TOML (``workflow = "jam"``, ``[grid]``, ``[fixed]``) or JSON
        (the same keys).

        Raises FileNotFoundError for a missing file and a ValueError that
        starts with the file's name for anything else wrong in it: not TOML
        or JSON, a key other than :data:`SWEEP_FILE_KEYS`, no ``workflow``, or
        a bad workflow or parameter (as :class:`Sweep`).  TOML is read with
        ``tomllib`` (Python 3.11+) or ``tomli`` (a dependency on 3.10).
        """
        path = Path(path)
        if path.suffix not in (".toml", ".json"):
            raise ValueError(f"{path}: a sweep file must end in .toml or .json")
        try:
            if path.suffix == ".toml":
                with open(path, "rb") as f:
                    data = _toml().load(f)
            else:
                data = json.loads(path.read_bytes())
            if not isinstance(data, dict):
                raise ValueError(f"a sweep file holds a table with the keys "
                                 f"{', '.join(SWEEP_FILE_KEYS)}, got {type(data).__name__}")
            unknown = sorted(set(data) - set(SWEEP_FILE_KEYS))
            if unknown:
                raise ValueError(f"unknown key {unknown[0]!r}: a sweep file has the keys "
                                 f"{', '.join(SWEEP_FILE_KEYS)}")
            if "workflow" not in data:
                raise ValueError(f"no workflow: add workflow = one of {tuple(WORKFLOWS)}")
            return cls(data["workflow"], data.get("grid", {}), data.get("fixed", {}))
        except ValueError as error:   # TOML's, JSON's and UTF-8's errors are ValueErrors
            raise ValueError(f"{path}: {error}") from error

    def tasks(self):
        """The tasks, in grid order: dicts of all parameters plus ``id``."""
        names = list(self.grid)
        out = []
        for values in itertools.product(*(self.grid[n] for n in names)):
            params = dict(DEFAULTS, **self.fixed, **dict(zip(names, values)))
            params["workflow"] = self.workflow
            out.append(dict(params, id=task_id(params)))
        return out


def _toml():
    """The TOML reader: tomllib (Python 3.11+) or tomli (3.10)."""
    try:
        import tomllib
    except ModuleNotFoundError:   # Python 3.10
        import tomli as tomllib
    return tomllib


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
def run_task(task, store, *, backend=None):
    """Run one task in this process and return its record (never raises: errors are recorded).

    ``store`` and ``backend`` as in :func:`open_store`.  The record is not
    appended to the store; for a :class:`DbStore` it carries the packing
    under ``"atoms"`` (what :meth:`DbStore.append` stores as the row's atoms).
    """
    packings = open_store(store, backend).packings
    return _run(_WORKFLOW_FUNCTIONS[task["workflow"]], task,
                None if packings is None else str(packings))


def _run(function, task, packings):
    """The record of ``task``, run by ``function`` here.  Its packing is written
    to the folder ``packings`` (extxyz, ``"packing"``: its path), or, when
    ``packings`` is None, kept in the record as an Atoms under ``"atoms"``, for
    the store to write (see :attr:`ResultsStore.packings`)."""
    start = time.perf_counter()
    record = {"id": task["id"], "params": {k: v for k, v in task.items() if k != "id"}}
    try:
        figures, atoms = function(task)
        done = {"status": "ok", "figures": json_safe(figures, strict=True)}
        if packings is None:
            done["atoms"] = atoms.copy()
        else:
            packing = Path(packings) / f"{task['id']}.extxyz"
            _write_atomically(packing, lambda path: write_packing(path, atoms))
            done["packing"] = str(packing)
        record.update(done)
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
    numbers = {k: v for k, v in summary.items() if isinstance(v, (int, float, np.generic))}
    return json_safe(numbers), atoms      # the summary's numbers, as Python numbers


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

    def run(self, function, task, packings, timeout):
        """The record of ``task``: its own, or a "timeout" or "error" one (``packings`` as in
        :func:`_run`)."""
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
            code = self._kill(packings)
            return _failed_record(task, "error", "the task process died or hung while starting "
                                  f"or loading the workflow (exit code {code})", 0.0)
        start = time.perf_counter()
        try:
            return self._ask(("run", key, task, packings), time.monotonic() + timeout)
        except TimeoutError:
            self._kill(packings)
            return _failed_record(task, "timeout", f"TimeoutError: the task took longer than "
                                  f"{timeout:g} s and was stopped", time.perf_counter() - start)
        except EOFError:
            code = self._kill(packings)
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
            # its own session: a Ctrl-C at the terminal interrupts the parent, which
            # then kills it, and is not a traceback of its own
            self._proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                                          pass_fds=(task_r, result_w), start_new_session=True)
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

    def _kill(self, packings):
        """Kill the process (and remove the packing it was writing to ``packings``); its exit
        code."""
        proc, self._proc = self._proc, None
        os.close(self._to)
        os.close(self._from)
        self._functions = {}
        if proc.poll() is None:
            proc.kill()
        code = proc.wait()
        if packings is not None:
            _remove_temp_files(packings,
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
            _, key, task, packings = message
            reply = _run(functions[key], task, packings)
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


def _run_remote(function, task, packings, timeout):
    """Run one task where Dask put it: in the worker (no timeout), or in a task process."""
    if timeout is None:
        return _run(function, task, packings)
    runner = getattr(_LOCAL, "runner", None)
    if runner is None:
        runner = _LOCAL.runner = _TaskProcess()
    return runner.run(function, task, packings, timeout)


# ---------------------------------------------------------------- the store
def _parse_record(line):
    """The record in one line (bytes, or str), or None if it is not a record."""
    try:
        value = json.loads(line.decode("utf-8") if isinstance(line, bytes) else line)
    except (UnicodeDecodeError, ValueError, RecursionError, TypeError):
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
    """Merge ``record`` into ``records`` (a dict id -> record, in order of first appearance);
    True if it is now the one kept for its id.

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
        return True
    return False


@typing.runtime_checkable
class ResultsStore(typing.Protocol):
    """What :func:`run_sweep` needs of a results store, and what every store promises.

    Implemented by :class:`JsonlStore` (a folder, the default) and
    :class:`DbStore` (an ASE database); :func:`open_store` picks one by name.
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
    5. One record per task id (see :func:`_merge_record`).
    6. Each task is run by one run at a time (see :class:`_Claims`).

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


def _packing_of(records, task_id):
    """The record of ``task_id`` if it is ok; else a KeyError or ValueError saying why
    there is no packing."""
    record = records.get(task_id)
    if record is None:
        raise KeyError(f"no record of task {task_id!r} in this store")
    if record["status"] != "ok":
        raise ValueError(f"task {task_id!r} has no packing: its record is {record['status']!r} "
                         f"({record.get('error', '')})")
    return record


class _ClaimsOfARun:
    """The claim half of :class:`ResultsStore`, shared by both stores: the methods go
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


class JsonlStore(_ClaimsOfARun):
    """The records of a sweep in ``<root>/results.jsonl``, one JSON line each, the
    packings in ``<root>/packings/`` (extxyz) and the claims of the runs on it
    in ``<root>/claims/``.

    How it keeps the promises of :class:`ResultsStore`:

    1. :meth:`append` returns once the line is on disk (fsync).
    2. Each record is one ``os.write`` of one line on an ``O_APPEND``
       descriptor, under an exclusive ``fcntl.flock`` of the file.
    3. A torn line (a writer killed mid-write) is never glued to a good one:
       under the lock, an append that finds the file not ending in a newline
       writes one first, so the torn piece stays a line of its own.
    4. The file is read as bytes and decoded line by line; a line that is not
       UTF-8, not JSON, or JSON that is not a record is skipped.  A last line
       complete but for its newline counts.
    5. :func:`_merge_record`, in file order.
    6. :class:`_Claims` in ``<root>/claims/``.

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


# ---------------------------------------------------------------- the database store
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

    How it keeps the promises of :class:`ResultsStore`:

    1. Each append is one ase.db write: one SQLite transaction, committed
       (and synced to disk: SQLite's default ``synchronous=FULL``) before
       :meth:`append` returns.
    2. SQLite's own locks serialise the writers of all processes (each waits
       up to ase.db's 20 s timeout); the tables are created under the claims'
       file lock (ase.db does not create them atomically).  ase.db's lock
       file (``<name>.lock``) is not used: a writer killed while holding it
       leaves it behind, and every later write would wait on it forever.
    3. A writer killed mid-transaction leaves a journal that the next
       connection rolls back: its row is absent and nothing else is touched.
    4. A row that is not a record is skipped: no ``data['record']``, data that
       does not decode, or text that is not a record (rows added by hand or by
       other programs).
    5. :func:`_merge_record`, in the order of row ids.
    6. :class:`_Claims` in ``claims``.

    :meth:`records` reads incrementally: the rows with ids above the last one
    read (SQLite never reuses a row id); rows deleted since are noticed by the
    row count, and then all rows are read again; as many rows deleted as added
    between two reads can escape it (``records(full=True)`` always reads them
    all).  SQLite's locks are POSIX locks: two runs on one database file on a
    network file system are only as safe as its POSIX locks are (SQLite's own
    warning); one run at a time is safe, since only its client writes.

    Parameters
    ----------
    name : str or pathlib.Path
        An SQLite file (any name; :func:`open_store` picks this store for
        names ending in ``.db``) or a server URL.
    claims : str or pathlib.Path, optional
        The folder of the claims (files, see :class:`_Claims`).  Default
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

    def _database(self):
        """The ase.db connection, the tables created if need be (one run at a time)."""
        if self._db is None:
            from ase.db import connect
            try:
                db = connect(str(self.path), type="extract_from_name" if self.server else "db",
                             use_lock_file=False)
            except ImportError as error:
                raise ImportError(f"{self.path}: ase.db needs the ase-db-backends package for a "
                                  f"database server (pip install ase-db-backends): {error}") \
                    from error
            with self.claims._locked():
                db.count()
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
        self._database().write(atoms, key_value_pairs=db_key_value_pairs(record), data=data)

    def records(self, *, full=False):
        """All records, one per task id (a dict id -> record, in order of first appearance),
        as appended; ``full``: read every row again."""
        if full:
            self._forget()
        if not self.server and not self.path.exists():
            self._forget()
            return {}
        db = self._database()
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


# ---------------------------------------------------------------- choosing a store
BACKENDS = ("jsonl", "db")


def open_store(store, backend=None, *, claims=None):
    """The results store named by ``store``.

    Parameters
    ----------
    store : str, pathlib.Path or ResultsStore
        A folder (:class:`JsonlStore`), a name ending in ``.db`` or a
        database server URL (:class:`DbStore`), or a store, returned as it is.
    backend : {None, "jsonl", "db"}
        None: chosen by the name, as above; ``"jsonl"`` or ``"db"``: that
        store whatever the name (e.g. an SQLite file named ``results.sqlite``).
    claims : str or pathlib.Path, optional
        For a database: the folder of the claims (see :class:`DbStore`);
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
    over one that is not, and otherwise the last one (see :func:`_merge_record`).
    """
    return list(open_store(store, backend).records(full=True).values())


# ---------------------------------------------------------------- running
def run_sweep(sweep, store, *, backend=None, client=None, workers=None, retry_failed=False,
              progress=True, timeout=None):
    """Run the tasks of ``sweep`` not yet in ``store``; return all its records.

    ``store``: a folder (records in ``<store>/results.jsonl``, packings in
    ``<store>/packings/``), an ASE database (a name ending in ``.db``, or a
    server URL: one row per task), or a store object; ``backend`` chooses
    between the first two whatever the name (see :func:`open_store`).  Each
    finished task is recorded as it finishes, by this process only (the
    client: workers send their records, and for a database the packing, back).

    ``client``: a ``dask.distributed.Client``, the string ``"serial"`` (run in
    this process, no Dask), or None (a LocalCluster of ``workers`` processes,
    one thread each; default one per core).  ``retry_failed`` runs again the
    tasks whose record is not ok (an error or a timeout).

    ``timeout``: seconds a task may run (None: no limit).  A task past it is
    stopped and recorded with status "timeout", and the sweep goes on.  With a
    timeout each task runs in a child process (:class:`_TaskProcess`, started
    once and replaced only when a task is stopped): in this process's child
    for a serial run, and in a child of the Dask worker otherwise, so a stuck
    task never holds a worker.  Without one, tasks run in this process
    (serial) or in the workers' own processes, as before.

    Several runs may share a store at once (processes, hosts on a shared file
    system): each task is claimed before it runs (``<store>/claims/<id>``, or
    ``<name>.claims/<id>`` for a database), a
    task claimed by a live other run is left to it, and a claim is released
    once the task's record is written; see :class:`_Claims` for when a claim of
    a dead run is taken over.  A serial run claims one task at a time, so two
    serial runs share the work; a Dask run claims all its tasks before it
    submits them.  The records returned are those in the store at the end, of
    this run and of others.

    In a folder, a packing is written by the task to a temporary file
    (``<id>.extxyz.tmp<pid>@<host>``) and renamed; the temporary file is
    removed if the write fails, and those of writers that died are removed
    when a sweep starts (see :func:`_remove_stale_temp_files`).
    """
    timeout = _check_timeout(timeout)
    results = open_store(store, backend)
    packings = None if results.packings is None else str(results.packings)
    if packings is not None:
        _remove_stale_temp_files(packings)
    tasks = sweep.tasks()

    def settled(record):
        return record is not None and (record["status"] == "ok" or not retry_failed)

    recorded = results.records()
    todo = [t for t in tasks if not settled(recorded.get(t["id"]))]
    bar = ProgressBar(len(tasks), label=f"sweep {sweep.workflow}", enabled=progress,
                      initial=len(tasks) - len(todo), unit="tasks")
    interrupted = False
    try:
        if client == "serial":
            _run_serial(todo, results, packings, timeout, settled, bar)
        elif todo:
            _run_on_dask(todo, results, packings, client, workers, timeout, settled, bar)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with sigint_ignored(interrupted):
            bar.close()
            results.close()
    recorded = results.records(full=True)
    if interrupted:
        raise SweepInterrupted(sum(t["id"] in recorded for t in tasks), len(tasks),
                               results.path) from None
    return [recorded[t["id"]] for t in tasks if t["id"] in recorded]


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by an interrupt (Ctrl-C), raised by :func:`run_sweep` once the
    run is wound up: its workers stopped (those of the LocalCluster it started;
    a given client's futures cancelled) and its claims released.

    Every record appended before stays, and running the same sweep on the
    same store again resumes it: only the tasks not recorded are run.

    Attributes
    ----------
    recorded : int
        Tasks of the sweep recorded in the store (by any run).
    total : int
        Tasks of the sweep.
    path : pathlib.Path or str
        Where the records are (:attr:`ResultsStore.path`).
    """

    def __init__(self, recorded, total, path):
        self.recorded, self.total, self.path = recorded, total, path
        super().__init__(f"{recorded} of {total} tasks recorded in {path}; run the sweep "
                         f"again on this store to resume")


def _check_timeout(timeout):
    if timeout is None:
        return None
    if (isinstance(timeout, (bool, np.bool_)) or not isinstance(timeout, numbers.Real)
            or not math.isfinite(timeout) or timeout <= 0):
        raise ValueError(f"timeout must be a positive number of seconds or None, got {timeout!r}")
    return float(timeout)


def _run_serial(todo, results, packings, timeout, settled, bar):
    runner = _TaskProcess() if timeout is not None else None
    try:
        for task in todo:
            if not _claim(results, task, settled):
                bar.update(1, f"elsewhere {task['id'][:8]}")
                continue
            try:
                function = _WORKFLOW_FUNCTIONS[task["workflow"]]
                if runner is None:
                    record = _run(function, task, packings)
                else:
                    record = runner.run(function, task, packings, timeout)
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


def _run_on_dask(todo, results, packings, client, workers, timeout, settled, bar):
    from dask.distributed import Client, as_completed
    claimed = [t for t in todo if _claim(results, t, settled)]
    if len(claimed) < len(todo):
        bar.update(len(todo) - len(claimed), "the rest claimed by another run, or done")
    todo = claimed
    if not todo:
        return
    own = client is None
    cluster = None
    futures = {}
    finished = False
    try:
        if own:
            workers = workers or os.cpu_count()
            bar.status(f"starting {workers} Dask worker{'s' * (workers != 1)}")
            with sigint_deferred():    # distributed's start, cut short, cannot be closed
                cluster, pids = _local_cluster(workers)
                bar.status(f"connecting {workers} Dask worker{'s' * (workers != 1)}")
                client = Client(cluster)
                client.wait_for_workers(workers, timeout=_STARTUP_LIMIT)
        bar.status("loading the compiled kernels on the workers")
        client.run(warm_up)   # compile (or load the cache of) the kernels once per worker
        bar.status("running")
        # A timeout is kept where the task runs (a task process in the worker, see
        # _run_remote): cancelling a Dask future cannot stop a running thread.
        futures = {client.submit(_run_remote, _WORKFLOW_FUNCTIONS[task["workflow"]], task,
                                 packings, timeout, key=f"task-{task['id']}",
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
        finished = True
    except KeyboardInterrupt:
        if cluster is not None:
            with sigint_ignored():
                _stop_cluster(client, cluster, pids)
            cluster = None
        raise
    finally:
        if futures and not own:
            client.cancel(list(futures))
        if cluster is not None:
            _close_cluster(client, cluster, finished)


def _local_cluster(workers):
    """A LocalCluster of ``workers`` processes of one thread each, which ignore SIGINT
    (see :func:`_stop_cluster`), without a dashboard (the scheduler's HTTP
    endpoint, on Dask's often taken default port 8787, on a free port of
    localhost); and the process ids of its workers, where they can be known.

    A process inherits an ignored SIGINT, so this process ignores it until
    the workers' processes have started (Linux: seen in ``/proc``; a fraction
    of a second: a Ctrl-C then is lost), not while they load and connect
    (seconds; wait for them with ``client.wait_for_workers``).  Where
    ``/proc`` cannot tell, it ignores SIGINT until they are connected.
    """
    from dask.distributed import LocalCluster
    cluster = LocalCluster(n_workers=0, threads_per_worker=1, processes=True,
                           dashboard_address=None,
                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    try:
        with sigint_ignored():
            before = _worker_processes()
            cluster.scale(workers)
            if before is None:
                cluster.wait_for_workers(workers, timeout=_STARTUP_LIMIT)
                return cluster, set()
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                started = _worker_processes() - before
                if len(started) >= workers:
                    break
                time.sleep(0.01)
            return cluster, started
    except BaseException:
        cluster.close()
        raise


def _worker_processes():
    """The process ids of this process's children that run a multiprocessing ``spawn_main``
    (Dask's worker processes; Linux), or None where ``/proc`` cannot tell."""
    me = os.getpid()
    try:
        threads = os.listdir(f"/proc/{me}/task")
    except OSError:
        return None
    found = set()
    for thread in threads:
        try:
            with open(f"/proc/{me}/task/{thread}/children") as f:
                children = [int(child) for child in f.read().split()]
        except FileNotFoundError:    # a thread that just ended
            continue
        except OSError:              # no children files (an older kernel)
            return None
        for child in children:
            try:
                with open(f"/proc/{child}/cmdline", "rb") as f:
                    if b"spawn_main" in f.read():
                        found.add(child)
            except OSError:          # a child that just ended
                continue
    return found


def _stop_cluster(client, cluster, pids):
    """Stop a LocalCluster (and its ``client``, if not None) at once, after an interrupt;
    ``pids``: its worker processes' ids known from their start.

    Its workers ignore SIGINT, so that a Ctrl-C (sent to the whole process
    group) does not leave each of them printing its own traceback; this
    process stops them.  A graceful close waits seconds for the running tasks
    (threads cannot be stopped), and for workers still starting, so the
    worker processes are killed (their task processes die with them) and the
    cluster is then closed as far as it closes in a few seconds, with the
    logging of distributed and tornado silenced.  Nothing recorded is lost:
    only this process writes records, and a worker's half-written packing is
    a temporary file, removed by the next run.
    """
    with _distributed_silenced():
        pids = set(pids)
        for nanny in list(cluster.workers.values()):
            with contextlib.suppress(Exception):
                nanny.close_gracefully()       # a worker that dies is not restarted
                pids.add(nanny.pid)
        for pid in pids - {None}:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(Exception):
            if client is not None:
                client.close(timeout=2)
            cluster.close(timeout=2)
        if cluster.status.name != "closed":
            cluster.shutdown_on_close = False   # nor wait for it at exit (distributed's atexit)


def _close_cluster(client, cluster, finished):
    """Close a LocalCluster this run started (and its ``client``, if not None), quietly.

    What distributed logs while its servers shut down is noise: a worker's
    heartbeat in flight while its own connections close logs an ERROR with
    two tracebacks ("Failed to communicate with scheduler during heartbeat",
    a known race of distributed's shutdown, dask/distributed#7105; rare:
    once in CI, none in 55 sweeps run to reproduce it).  So its logging is
    silenced in this process (the scheduler's and the nannies') while it
    closes, and, when the run ``finished`` (every task recorded: nothing a
    worker says now concerns a task), in the worker processes first.
    """
    with _distributed_silenced():
        try:
            if finished and client is not None:
                with contextlib.suppress(Exception):
                    client.run(_silence_distributed)
        finally:                 # closed even when a Ctrl-C cuts the workers' silencing short
            if client is not None:
                client.close()
            cluster.close()


_DISTRIBUTED_LOGGERS = ("distributed", "tornado", "asyncio")


def _distributed_loggers():
    """The loggers of distributed, tornado and asyncio in this process, children with a
    level of their own included (distributed's logging configuration gives
    ``distributed.client`` and ``tornado.application`` theirs)."""
    import logging
    names = [name for name in list(logging.root.manager.loggerDict)
             if name.split(".")[0] in _DISTRIBUTED_LOGGERS]
    return [logging.getLogger(name) for name in sorted(set(names) | set(_DISTRIBUTED_LOGGERS))]


def _silence_distributed():
    """Silence the loggers of distributed, tornado and asyncio in this process (for good:
    a Dask worker about to be closed)."""
    import logging
    for logger in _distributed_loggers():
        logger.setLevel(logging.CRITICAL + 1)


@contextlib.contextmanager
def _distributed_silenced():
    """The loggers of distributed, tornado and asyncio silenced in this process inside the
    block, their levels put back after it."""
    loggers = _distributed_loggers()
    levels = [logger.level for logger in loggers]
    _silence_distributed()
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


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
