"""Running a sweep: :func:`run_sweep`, in this process (serial) or on Dask (imported only
here, inside the functions: it is optional), with the LocalCluster it starts, its stop
after an interrupt and its quiet close; :class:`SweepInterrupted`."""
import contextlib
import math
import numbers
import os
import signal
import time

import numpy as np

from ..interrupts import sigint_deferred, sigint_ignored
from ..progress import ProgressBar
from .errors import StorageError
from .records import _of_tasks
from .store import open_store
from .tasks import (_STARTUP_LIMIT, _WORKFLOW_FUNCTIONS, _failed_record, _remove_stale_temp_files,
                    check_task,
                    _run, _run_remote, _TaskProcess, warm_up)


def checked_tasks(sweep):
    """The tasks of ``sweep``, each checked by its workflow's own argument checks
    (:func:`.tasks.check_task`): a ValueError naming the parameter for a value a workflow
    would refuse."""
    tasks = sweep.tasks()
    for task in tasks:
        check_task(task)
    return tasks


def run_sweep(sweep, store, *, backend=None, client=None, workers=None, retry_failed=False,
              progress=True, timeout=None):
    """Run the tasks of ``sweep`` not yet in ``store``; return all its records (a record stored
    under the id an earlier version gave the task counts as the task's: see
    :func:`.records._of_tasks`).

    ``store``: a folder (records in ``<store>/results.jsonl``, packings in
    ``<store>/packings/``), an ASE database (a name ending in ``.db``, or a
    server URL: one row per task), or a store object; ``backend`` chooses
    between the first two whatever the name (see :func:`.open_store`).  Each
    finished task is recorded as it finishes, by this process only (the
    client: workers send their records, and for a database the packing, back).

    ``client``: a ``dask.distributed.Client``, the string ``"serial"`` (run in
    this process, no Dask), or None (a LocalCluster of ``workers`` processes,
    one thread each; default one per core).  Every task's kernels run on one
    thread, whichever the backend, so the records do not depend on it (one
    large packing on every core: call its workflow directly,
    :mod:`ase_granular.threads`).  ``retry_failed`` runs again the tasks whose
    record is not ok (an error or a timeout).

    ``timeout``: seconds a task may run (None: no limit).  A task past it is
    stopped and recorded with status "timeout", and the sweep goes on.  With a
    timeout each task runs in a child process (:class:`.tasks._TaskProcess`, started
    once and replaced only when a task is stopped): in this process's child
    for a serial run, and in a child of the Dask worker otherwise, so a stuck
    task never holds a worker.  Without one, tasks run in this process
    (serial) or in the workers' own processes, as before.

    Several runs may share a store at once (processes, hosts on a shared file
    system): each task is claimed before it runs (``<store>/claims/<id>``, or
    ``<name>.claims/<id>`` for a database), a
    task claimed by a live other run is left to it, and a claim is released
    once the task's record is written; see :class:`.claims._Claims` for when a claim of
    a dead run is taken over.  A serial run claims one task at a time, so two
    serial runs share the work; a Dask run claims all its tasks before it
    submits them.  The records returned are those in the store at the end, of
    this run and of others.

    Before any work (nothing is opened or written), every task is checked by
    its workflow's own argument checks (:func:`.tasks.check_task`): a value a
    workflow would refuse (``n = -3``, ``pressure = 0``) is a ValueError naming
    the parameter, not a failed task.

    In a folder, a packing is written by the task to a temporary file
    (``<id>.extxyz.tmp<pid>@<host>``) and renamed; the temporary file is
    removed if the write fails, and those of writers that died are removed
    when a sweep starts (see :func:`.tasks._remove_stale_temp_files`).
    """
    timeout = _check_timeout(timeout)
    tasks = checked_tasks(sweep)
    results = open_store(store, backend)
    packings = None if results.packings is None else str(results.packings)
    if packings is not None:
        _remove_stale_temp_files(packings)
    ids = [t["id"] for t in tasks]

    def settled(record):
        return record is not None and (record["status"] == "ok" or not retry_failed)

    recorded = _of_tasks(results.records(), ids)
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
    recorded = _of_tasks(results.records(full=True), ids)
    if interrupted:
        raise SweepInterrupted(len(recorded), len(tasks), results.path) from None
    return [recorded[i] for i in ids if i in recorded]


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
        Where the records are (:attr:`.ResultsStore.path`).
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
    """Claim ``task`` if no other run has it and no record settles it since the run began
    (one under its id: the records of other spellings of its parameters were all read
    when the run began, see :func:`.records._of_tasks`)."""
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
            if isinstance(record, StorageError):   # its packing could not be written
                raise record
            results.append(record)
            results.release(task["id"])
            bar.update(1, f"{record['status']} {task['id'][:8]}")
        finished = True
    except StorageError:
        finished = True    # nothing more is recorded: what the workers say now concerns no task
        raise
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
