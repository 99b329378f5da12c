"""Ctrl-C around compiled code: a KeyboardInterrupt, never a crash (layer: minimisers' helper).

Compiled (numba) code calls Python code while it boxes what it returns: the
class of a returned array (or named tuple) comes from
``numba.core.serialize._numba_unpickle``, and a named tuple is built by its
``__new__``.  numba does not check for an exception raised there.  A
KeyboardInterrupt raised there ends the call in a SystemError chained from
it; in a named tuple's ``__new__`` it killed the process (no compiled loop
of the package returns one any more, :func:`ase_granular.optimize._plain`).
A compiled FIRE run returns thousands of times a second, so a Ctrl-C lands
there often.

:func:`safe_interrupts` delays such an interrupt by 10 ms, to whatever runs
then.  The long-running entry points use it (the package FIRE's and
Newton's ``run``, ``jam``, ``quasistatic_shear``, and every command of the
CLI and the examples).  It acts only in the main thread, and only over
Python's own SIGINT handler: a handler of the caller's (IPython's, Dask's)
is kept as it is, and nested uses are free.
"""
import _thread
import contextlib
import functools
import signal
import threading

_GUARDING = threading.Event()   # set while safe_interrupts is in force


@contextlib.contextmanager
def safe_interrupts():
    """Within: Ctrl-C raises KeyboardInterrupt, but not inside Python code that compiled
    code calls while it boxes its results (there, 10 ms later)."""
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    previous = signal.signal(signal.SIGINT, _on_sigint)
    _GUARDING.set()
    try:
        yield
    finally:
        _GUARDING.clear()
        signal.signal(signal.SIGINT, previous)


def guarded(function):
    """``function`` run within :func:`safe_interrupts` (a decorator; signature kept)."""
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with safe_interrupts():
            return function(*args, **kwargs)
    return wrapper


def _interrupt_again():
    if _GUARDING.is_set():     # not once the guarded call is over
        _thread.interrupt_main()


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


def _on_sigint(signum, frame):
    if frame is not None and _called_by_compiled_code(frame):
        threading.Timer(0.01, _interrupt_again).start()
        return
    raise KeyboardInterrupt
