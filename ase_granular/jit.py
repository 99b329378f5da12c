"""Compiled code: the package's two numba decorators, and a notice when they compile.

Every compiled function of the package is decorated with :data:`jit` (a
loop: ``cache=True``, no fast-math, no bounds checks, releases the GIL),
:data:`pjit` (the same, threaded: its ``prange`` loops run in parallel) or
:data:`inline` (a small function inlined into its callers' numba IR, so that
constant arguments fold away; a ``prange`` in it is a plain ``range`` under
:data:`jit`).  numba compiles a function on its first call
and caches the machine code on disk (in ``__pycache__`` next to the module,
or in ``NUMBA_CACHE_DIR``), so only the first use of a path after an install
or an upgrade waits for the compiler; later processes load the cache.
numba invalidates a function's cache when its own source file changes, not
when a function it calls changes in another file (numba's documented cache
limitation): an install rewrites every file, but after editing, say, an
:data:`inline` helper in one module in an editable checkout, delete the
``*.nbi`` / ``*.nbc`` files under ``ase_granular/`` (or ``NUMBA_CACHE_DIR``)
so that its callers in other modules are compiled again.
``docs/performance.md`` ("Memory and compilation") has the measured times
per entry point.

That first compilation prints one line to stderr (:data:`NOTICE`), once per
process, when the compiler starts on one of the package's functions; a run
from the cache prints nothing.  It listens to numba's ``"numba:compile"``
event (``numba.core.event``), which is broadcast only on a real compilation,
so the notice costs nothing on the hot paths.
"""
import sys

import numba
import numba.extending

jit = numba.njit(cache=True, fastmath=False, boundscheck=False, nogil=True)
inline = numba.njit(cache=True, inline="always")
#: a threaded entry point: as :data:`jit`, its ``prange`` loops (also those of the inline
#: functions it calls) run on numba's threads (:mod:`ase_granular.threads`)
pjit = numba.njit(cache=True, fastmath=False, boundscheck=False, nogil=True, parallel=True)


@numba.extending.intrinsic
def fma(typingctx, a, b, c):
    """``a b + c`` rounded once (LLVM's ``llvm.fma.f64``), in compiled code only.

    One instruction where the processor has a fused multiply-add; elsewhere
    LLVM calls the C library's ``fma``, slower but as exact.  Python 3.11 has
    no ``math.fma``, hence this intrinsic.
    """
    f64 = numba.core.types.float64
    if not all(isinstance(x, numba.core.types.Float) for x in (a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        return builder.fma(*(context.cast(builder, v, t, f64)
                             for v, t in zip(args, signature.args)))
    return f64(f64, f64, f64), codegen

NOTICE = ("ase-granular: compiling its kernels on first use (cached on disk afterwards): "
          "about 10 s for energy, forces and stress, half a minute for every path")


def _listen():
    """Register the one-line notice on numba's compile event (if numba has the event API)."""
    try:
        from numba.core import event
    except ImportError:                         # pragma: no cover - older numba
        return None

    class _Notice(event.Listener):
        printed = False

        def on_start(self, ev):
            if self.printed:
                return
            function = getattr(ev.data.get("dispatcher"), "py_func", None)
            module = getattr(function, "__module__", None) or ""
            if module.split(".")[0] == __name__.split(".")[0]:
                self.printed = True
                try:                            # an exception here would fail the compilation
                    print(NOTICE, file=sys.stderr, flush=True)
                except (OSError, ValueError, AttributeError):   # stderr closed, a broken pipe
                    pass

        def on_end(self, ev):
            pass

    listener = _Notice()
    event.register("numba:compile", listener)
    return listener


_listener = _listen()
