"""One task of a sweep: :func:`run_task`, the workflows' code, the packing written
atomically; and the task process that runs tasks one at a time and is replaced when
one outlives its deadline (:class:`_TaskProcess`, for ``run_sweep(..., timeout=...)``)."""
import math
import os
import pickle
import re
import select
import signal
import struct
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from ..io import json_safe, write_packing
from ..threads import threads
from .claims import _HOST, _pid_alive
from .errors import StorageError, _writing
from .spec import packing_arguments, task_parameters
from .store import open_store


def run_task(task, store, *, backend=None):
    """Run one task in this process and return its record (the task's errors are in it; a
    packing that cannot be written raises a :class:`.StorageError`, not the task's error).

    ``store`` and ``backend`` as in :func:`.open_store`.  The record is not
    appended to the store; for a :class:`.DbStore` it carries the packing
    under ``"atoms"`` (what :meth:`.DbStore.append` stores as the row's atoms).
    """
    packings = open_store(store, backend).packings
    return _run(_WORKFLOW_FUNCTIONS[task["workflow"]], task,
                None if packings is None else str(packings))


def _run(function, task, packings):
    """The record of ``task``, run by ``function`` here.  Its packing is written
    to the folder ``packings`` (extxyz, ``"packing"``: its path), or, when
    ``packings`` is None, kept in the record as an Atoms under ``"atoms"``, for
    the store to write (see :attr:`.ResultsStore.packings`).

    A packing that cannot be written (a full disk, a store that cannot be
    written) raises a :class:`.StorageError`: the store's failure, not the
    task's, so it is not recorded and a rerun computes the task.

    A task's kernels run on one thread (:func:`ase_granular.threads.threads`),
    whichever backend runs it: an ensemble spreads over its tasks, one per
    core, and its records do not depend on the backend (a thread count
    changes the last bits: :mod:`ase_granular.threads`)."""
    start = time.perf_counter()
    record = {"id": task["id"], "params": task_parameters(task)}
    try:
        with threads(1):
            figures, atoms = function(task)
        done = {"status": "ok", "figures": json_safe(figures, strict=True)}
        if packings is None:
            done["atoms"] = atoms.copy()
        else:
            packing = Path(packings) / f"{task['id']}.extxyz"
            with _writing(packing):
                _write_atomically(packing, lambda path: write_packing(path, atoms))
            done["packing"] = str(packing)
        record.update(done)
    except StorageError:
        raise
    except Exception as error:  # a failed task must not stop the sweep
        record.update(status="error", error=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(limit=5))
    record["seconds"] = time.perf_counter() - start
    return record


def check_task(task):
    """Refuse, before any work, a task its workflow would refuse: the workflows' own
    argument checks (random_packing's, the calculator's, jam's, quasistatic_shear's and
    cyclic_shear's), their ValueError prefixed with the sweep's names of the parameters."""
    from ..calculator import GranularCalculator
    from ..cycles import check_cycle_arguments
    from ..jamming import check_cell_mode, check_target_pressure
    from ..packing import check_packing_arguments
    from ..shear import check_shear_arguments, check_strain_grid
    checks = [("n, phi0, seed, sizes, ratio, fraction, polydispersity (random_packing's; "
               "at its default, each of the last three counts as not given)",
               lambda: check_packing_arguments(task["n"], task["phi0"],
                                               **packing_arguments(task))),
              ("alpha", lambda: GranularCalculator(alpha=task["alpha"])),
              ("pressure", lambda: check_target_pressure(task["pressure"])),
              ("cell", lambda: check_cell_mode(task["cell"]))]
    if task["workflow"] == "shear":
        checks.append(("max_strain, strain_step",
                       lambda: check_strain_grid(task["max_strain"], task["strain_step"])))
    if task["workflow"] == "cyclic":
        checks.append(("amplitude, cycles, strain_step",
                       lambda: check_cycle_arguments(task["amplitude"], task["cycles"],
                                                     task["strain_step"])))
    if task["workflow"] in ("shear", "cyclic"):
        checks.append(("mode, ensemble",
                       lambda: check_shear_arguments(task["mode"], task["ensemble"],
                                                     _shear_pressure(task))))
    for names, check in checks:
        try:
            check()
        except (ValueError, TypeError) as error:
            raise ValueError(f"{names}: {error}") from None


def _jammed(task):
    from ..calculator import GranularCalculator
    from ..jamming import jam
    from ..packing import random_packing
    atoms = random_packing(int(task["n"]), float(task["phi0"]), **packing_arguments(task))
    atoms.calc = GranularCalculator(alpha=float(task["alpha"]))
    summary = jam(atoms, float(task["pressure"]), cell=task["cell"])
    numbers = {k: v for k, v in summary.items() if isinstance(v, (int, float, np.generic))}
    # the summary's numbers (escapes among them), as Python numbers, and the verdict of
    # the certificate ("jammed", "shear-unstable" or "not jammed")
    return dict(json_safe(numbers), certificate=summary["certificate"]), atoms


def _shear_pressure(task):
    """The pressure a shear task's shear holds: at fixed pressure the jam's target, else
    None (the cell's size fixed)."""
    return float(task["pressure"]) if task["ensemble"] == "pressure" else None


def _jam_task(task):
    return _jammed(task)


def _shear_task(task):
    from ..shear import quasistatic_shear
    figures, atoms = _jammed(task)
    records = quasistatic_shear(atoms, float(task["max_strain"]), float(task["strain_step"]),
                                mode=task["mode"], ensemble=task["ensemble"],
                                pressure=_shear_pressure(task), progress=False)
    stress = np.array([r["shear_stress"] for r in records])
    figures.update(
        mean_shear_stress=float(stress[len(stress) // 2:].mean()),
        max_shear_stress=float(stress.max()),
        contact_changes=int(sum(r["contacts_made"] + r["contacts_broken"] for r in records)),
        stress_drops=int(np.count_nonzero(np.diff(stress) < 0)),
        final_strain=float(records[-1]["strain"]))
    return figures, atoms


def _moduli_task(task):
    from ..elasticity import elastic_constants
    figures, atoms = _jammed(task)
    moduli = elastic_constants(atoms)
    figures.update(shear_modulus=float(moduli.shear_modulus),
                   bulk_modulus=float(moduli.bulk_modulus))
    return figures, atoms


def _cyclic_task(task):
    """The jam's figures, then the cyclic shear's: the limit cycle (``limit_cycle_reached``,
    ``limit_cycle_period``, ``limit_cycle_transient``: None when not reached), the
    stroboscopic MSD after the last cycle (``msd``) and of each cycle
    (``msd_per_cycle``, a list, cycle 0 first, and ``final_msd_per_cycle``, the last
    cycle's), both in mean diameters squared, ``n_cycles``, and the packing's summary at
    the end (``final_<key>`` for each key of analysis.packing_summary: its
    ``final_shear_stress`` is sigma_xy in either mode)."""
    from ..analysis import packing_summary
    from ..cycles import cyclic_shear
    figures, atoms = _jammed(task)
    result = cyclic_shear(atoms, float(task["amplitude"]), int(task["cycles"]),
                          float(task["strain_step"]), mode=task["mode"],
                          ensemble=task["ensemble"], pressure=_shear_pressure(task))
    cycle = result.limit_cycle
    figures.update(limit_cycle_reached=bool(cycle.reached), limit_cycle_period=cycle.period,
                   limit_cycle_transient=cycle.transient, msd=float(result.msd[-1]),
                   msd_per_cycle=[float(m) for m in result.msd_per_cycle],
                   final_msd_per_cycle=float(result.msd_per_cycle[-1]),
                   n_cycles=int(result.cycles))
    figures.update({f"final_{key}": value
                    for key, value in json_safe(packing_summary(atoms)).items()})
    return figures, atoms


_WORKFLOW_FUNCTIONS = {"jam": _jam_task, "shear": _shear_task, "moduli": _moduli_task,
                       "cyclic": _cyclic_task}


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


def _failed_record(task, status, error, seconds):
    return {"id": task["id"], "params": task_parameters(task),
            "status": status, "error": error, "seconds": seconds}


def warm_up():
    """Load the compiled kernels in this process (a small evaluation and FIRE run)."""
    from ..calculator import GranularCalculator
    from ..optimize import FIRE
    from ..packing import random_packing
    atoms = random_packing(8, 0.9, seed=0)
    atoms.calc = GranularCalculator()
    atoms.get_stresses()
    FIRE(atoms, logfile=None).run(fmax=1e-6, steps=10)
    FIRE(atoms, logfile=None, pressure=1e-2).run(fmax=1e-6, steps=10)
    return True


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
            reply = self._ask(("run", key, task, packings), time.monotonic() + timeout)
        except TimeoutError:
            self._kill(packings)
            return _failed_record(task, "timeout", f"TimeoutError: the task took longer than "
                                  f"{timeout:g} s and was stopped", time.perf_counter() - start)
        except EOFError:
            code = self._kill(packings)
            return _failed_record(task, "error", f"the task process died (exit code {code})",
                                  time.perf_counter() - start)
        if isinstance(reply, StorageError):   # its packing could not be written: not recorded
            raise reply
        return reply

    def close(self):
        if self._proc is not None:
            self._kill(None)

    def _start(self):
        task_r, task_w = os.pipe()
        result_r, result_w = os.pipe()
        code = (f"import sys; sys.path[:] = {list(sys.path)!r}; "
                f"from {__name__} import _serve; "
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


#: the longest wait of one ``poll`` (milliseconds, a C int): a longer timeout waits in turns
_LONGEST_POLL_MS = 2**31 - 1


def _wait_readable(poller, deadline):
    """Until ``fd`` is readable (True) or ``deadline`` has passed (False), however far off."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        if poller.poll(min(math.ceil(left * 1000), _LONGEST_POLL_MS)):
            return True


def _read_exactly(fd, size, deadline):
    poller = select.poll()
    poller.register(fd, select.POLLIN)
    chunks = []
    while size:
        if deadline is not None and not _wait_readable(poller, deadline):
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
            try:
                reply = _run(functions[key], task, packings)
            except StorageError as error:     # raised in the parent (see _TaskProcess.run)
                reply = error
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
    """Run one task where Dask put it: in the worker (no timeout), or in a task process.
    Its record, or the :class:`.StorageError` of its packing, for the client to raise
    (returned: a task that raises is logged by the worker with its traceback)."""
    try:
        if timeout is None:
            return _run(function, task, packings)
        runner = getattr(_LOCAL, "runner", None)
        if runner is None:
            runner = _LOCAL.runner = _TaskProcess()
        return runner.run(function, task, packings, timeout)
    except StorageError as error:
        return error
