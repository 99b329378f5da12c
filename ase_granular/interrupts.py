"""Ctrl-C around compiled code: a KeyboardInterrupt, never a crash (layer: minimisers' helper).

Compiled (numba) code calls Python code while it boxes what it returns: the
class of a returned array (or named tuple) comes from
``numba.core.serialize._numba_unpickle``, and a named tuple is built by its
``__new__``.  numba does not check for an exception raised there.  A
KeyboardInterrupt raised there ends the call in a SystemError chained from
it; in a named tuple's ``__new__`` it killed the process (no compiled loop
of the package returns one any more, :func:`ase_granular.optimize.fire_step._plain`).
A compiled FIRE run returns thousands of times a second, so a Ctrl-C lands
there often.

:func:`safe_interrupts` delays such an interrupt by 10 ms, to whatever runs
then, or to the end of the guarded block if that comes first.  The
long-running entry points use it (the package FIRE's and
Newton's ``run``, ``jam``, ``quasistatic_shear``, and every command of the
CLI and the examples).  It acts only in the main thread, and only over
Python's own SIGINT handler: a handler of the caller's (IPython's, Dask's)
is kept as it is, and nested uses are free.

The package's other SIGINT policy is here too, for the sweeps' winding up
(:mod:`ase_granular.sweep`): :func:`sigint_ignored` (Ctrl-C ignored inside
a block, and by the processes started in it) and :func:`sigint_deferred`
(Ctrl-C raised when a block that must not be cut short ends).
"""
import _thread
import contextlib
import functools
import signal
import threading


class _State:
    generation = 0    # advanced at each guard's start and end: a timer of another is void
    deferred = 0      # interrupts deferred in this guard and not yet raised


_STATE = _State()
_LOCK = threading.Lock()   # a timer's hand-over against the guard's end (never in a handler)


class safe_interrupts:
    """Within: Ctrl-C raises KeyboardInterrupt, but not inside Python code that compiled
    code calls while it boxes its results (there, 10 ms later, or at the end of the
    block if that comes first).

    An interrupt is never lost: a deferred one that no timer has handed on
    yet (a loaded machine runs a timer late) is raised when the block ends.
    The SIGINT handler takes no lock (it runs in the main thread, which may
    hold one), and defers inside the guard's own entry and exit, so that
    the guard always puts the previous handler back.
    """

    def __enter__(self):
        self._previous = None
        if threading.current_thread() is not threading.main_thread() \
                or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            return self            # another thread, another handler, or nested: nothing
        with _LOCK:
            _STATE.generation += 1
            _STATE.deferred = 0
        self._previous = signal.signal(signal.SIGINT, _on_sigint)
        return self

    def __exit__(self, kind, value, traceback):
        if self._previous is None:
            return False
        with _LOCK:
            _STATE.generation += 1                      # its pending timers are void
            signal.signal(signal.SIGINT, self._previous)
            deferred, _STATE.deferred = _STATE.deferred, 0
        if deferred and not (kind is not None and issubclass(kind, KeyboardInterrupt)):
            raise KeyboardInterrupt
        return False


def guarded(function):
    """``function`` run within :func:`safe_interrupts` (a decorator; signature kept)."""
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with safe_interrupts():
            return function(*args, **kwargs)
    return wrapper


def _interrupt_again(generation):
    """Hand a deferred interrupt on to the main thread, if its guard is still in force."""
    with _LOCK:
        if generation == _STATE.generation and _STATE.deferred:
            _thread.interrupt_main()   # to the SIGINT handler in force when it is handled


def _called_by_compiled_code(frame):
    """Whether ``frame`` is a named tuple's ``__new__`` or runs under numba's unpickling
    of a constant (see the module docstring)."""
    if frame.f_code.co_filename == "<string>" and frame.f_code.co_name in ("<lambda>", "__new__"):
        return True
    while frame is not None:
        if frame.f_code.co_name == "_numba_unpickle":
            return True
        frame = frame.f_back
    return False


_GUARD_CODE = (safe_interrupts.__enter__.__code__, safe_interrupts.__exit__.__code__)


def _on_sigint(signum, frame):
    if frame is not None and (frame.f_code in _GUARD_CODE or _called_by_compiled_code(frame)):
        _STATE.deferred += 1
        threading.Timer(0.01, _interrupt_again, args=(_STATE.generation,)).start()
        return
    _STATE.deferred = 0
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigint_ignored(ignore=True):
    """Ignore SIGINT (Ctrl-C) inside the block, when ``ignore`` and in the main thread.

    Two uses: processes started inside the block inherit the ignoring (Dask's
    workers: Ctrl-C reaches the whole process group, and the sweep winds
    them up itself), and the winding up after an interrupt is not itself cut
    short by a second Ctrl-C.  A SIGINT handler not set from Python is kept.
    """
    if not ignore or threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is None:   # a handler not set from Python
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def sigint_deferred():
    """A SIGINT (Ctrl-C) inside the block raises KeyboardInterrupt when the block ends
    (in the main thread; elsewhere Python raises none).  For a block that must
    not be cut short: distributed's start of a cluster, cut short, cannot be closed."""
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is None:
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt
