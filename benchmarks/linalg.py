"""The linear algebra of the Newton minimiser, chosen by measurement (issue 14, part 5).

    python benchmarks/linalg.py                               # N = 1024, 4096, 16384, 65536
    python benchmarks/linalg.py --smoke                       # N = 256, one repeat, seconds
    python benchmarks/linalg.py --sizes 1024,4096 --json /tmp/linalg.json --repeats 5
    python benchmarks/linalg.py --only "package,LDLFactor,CHOLMOD s"   # some cases only
    python benchmarks/linalg.py --report /tmp/linalg.json             # re-print the tables

Results and the conclusion drawn from them: ``docs/linalg.md``.

For each N a mechanically stable packing (``random_packing(N, 0.87, seed=N)``,
``GranularCalculator()``, the package FIRE to ``fmax = 1e-10``; cached as
``.npz`` in ``--cache``, default ``/tmp/ase_granular_linalg``) gives the
backbone Newton matrix ``A0`` exactly as ``Newton._newton_step`` assembles it
(``calc.get_hessian``, ``backbone_rattlers``, the best connected disc pinned,
``backbone_matrix`` in place) and ``b0``, the affine shear forces ``Xi``
(``elasticity.affine_part``, column ``2 eta_xy``; zero on the rattlers): the
right-hand side of the AQS linear-response predictor.  The next AQS step's
``A1, b1`` are the same at the next minimum: ``shear.apply_shear(atoms, 1e-4,
cell)`` then FIRE to ``1e-10`` again (cached too), with A0's pin.  The
affine state itself is only reported (its pattern change and negative
pivots): if its matrix is indefinite (a plastic event ahead: Newton falls
back to FIRE there and refactorises after it; seed 1024 at N = 1024) the
step is taken the other way, ``-1e-4``, so that ``A1`` is that of an elastic
step, the common case.  So the ``A1`` cases (refactorisation in a kept
ordering, stale factors and hierarchies, warm starts) are those of the
predictor solve at step k + 1 with what step k left, with
the same pin.  Every case solves to ``||b - A x|| <= 1e-10 ||b||`` (direct
solvers: one solve, plus iterative-refinement steps if needed, counted) and
reports its setup and solve time (median of the repeats, min..max), its
iterations, the factor or hierarchy size and the peak RSS above the
process's resident set before the case (``/proc/self/clear_refs``).  All the
cases of one N run interleaved, repeat after repeat, so that the shared
machine's load falls on all alike.  BLAS runs single-threaded
(``OPENBLAS_NUM_THREADS=1`` unless set): the machine has two shared cores.

Cases
-----
- ``superlu MMD`` / ``superlu COLAMD``: ``scipy.sparse.linalg.splu`` with that
  ordering and its default (partial) pivoting; ``lu.solve``.
- ``package: symmetric_lu``: the solver of ``Newton`` at commit 11fd30b:
  :func:`ase_granular.modes.symmetric_lu` (``MMD_AT_PLUS_A``, diagonal
  pivots, symmetric mode) plus the factor's arrays for the compiled CG
  (``_factor_arrays``, copied here from that commit), solved by compiled
  PCG (one iteration on a current factor).  Its memory counts both copies
  (SuperLU's and the arrays), as ``Newton`` kept both.
- ``package: reused ordering``: ``A1`` factorised in ``A0``'s ordering
  (``permuted_csr`` then ``NATURAL``), as ``Newton._factorise`` refactorises.
- ``stale LU -> PCG``: ``A0``'s package factor preconditioning the compiled CG
  on ``A1`` (from zero, as a Newton direction; and warm, from ``A0``'s solution).
- ``ldl``: :class:`ase_granular.ldl.LDLFactor` (``L D L^T`` on a disc-level
  minimum-degree order: Newton's solver since 0a87938), where the tree has
  it: fresh on ``A0``, on ``A1`` in ``A0``'s order, each with every
  ``method`` it offers (``ldl``: the compiled up-looking one; ``superlu``:
  SuperLU's supernodal one read as ``L D L^T``; 0a87938 has only the first),
  and its default factor of ``A0`` stale on ``A1``.
- ``cholmod``: scikit-sparse, ``simplicial`` / ``supernodal`` with AMD or METIS
  (skipped, with the reason, if ``sksparse`` does not import); ``refactor``:
  ``A0``'s symbolic analysis reused for ``A1`` (numeric factorisation only).
- ``ILU-PCG``: ``spilu`` (scipy's defaults; and the ``basic`` drop rule with a
  symmetric ordering and diagonal pivots at two drop tolerances) as the
  preconditioner of ``scipy.sparse.linalg.cg``, at most 500 iterations.
- ``AMG-PCG``: pyamg smoothed aggregation on the 2x2 block (BSR) matrix,
  near-null space the two translations, symmetric, with the default and the
  energy-minimising prolongation smoother, one V-cycle preconditioning
  ``cg``; ``stale AMG``: ``A0``'s hierarchy on ``A1``, from zero and warm from
  ``A0``'s solution (the AQS use).  Skipped with a message without pyamg
  (``python -m pip install pyamg``; not a dependency of the package).
- ``Jacobi-PCG``: ``cg`` with the inverse diagonal, at most 20000 iterations.

Nothing asserts on a time.
"""
import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numba  # noqa: E402
import numba.extending  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ase import Atoms  # noqa: E402

from ase_granular import GranularCalculator, random_packing  # noqa: E402
from ase_granular.elasticity import affine_part  # noqa: E402
from ase_granular.modes import negative_pivots, symmetric_lu  # noqa: E402
from ase_granular.optimize.newton import _typical, backbone_matrix, backbone_rattlers  # noqa: E402
from ase_granular.optimize import FIRE, fire_parameters  # noqa: E402
from ase_granular.shear import apply_shear  # noqa: E402

try:                                  # the compiled LDL^T, where the work tree has it
    from ase_granular.ldl import LDLFactor, ldl_solve_into
    LDL = None
except ImportError as error:
    LDLFactor = ldl_solve_into = None
    LDL = f"ase_granular.ldl not importable ({error}): its cases skipped"

try:
    import pyamg
    PYAMG = None
except ImportError as error:          # not a dependency
    pyamg = None
    PYAMG = f"pyamg not installed ({error}): AMG cases skipped (python -m pip install pyamg)"

try:
    from sksparse import cholmod
    CHOLMOD = None
except ImportError as error:
    cholmod = None
    CHOLMOD = (f"scikit-sparse not importable ({error}): CHOLMOD cases skipped (it builds "
               "against SuiteSparse's headers: libsuitesparse-dev; scikit-sparse 0.5 needs "
               "SuiteSparse 7, 0.4.16 builds on Debian 12's 5.12)")

PHI = 0.87
PACKING_FMAX = 1e-10
RTOL = 1e-10
STRAIN = 1e-4
SIZES = (1024, 4096, 16384, 65536)
ILU_MAXITER = 500
AMG_MAXITER = 2000
JACOBI_MAXITER = 20000
MB = 1e6
#: cases too slow to repeat above some N (measured once in a trial run, quoted in the table)
MAX_N = {"SuperLU MMD_AT_PLUS_A": (4096, "partial pivoting leaves the symmetric structure: "
                                         "108 s at N = 16384 in a trial run")}


# ------------------------------------------------------------------ the SuperLU path of 11fd30b
# ``Newton._factorise`` and ``Newton._cg`` as of commit 11fd30b (before ase_granular.ldl),
# copied so that these rows measure that solver whatever newton.py holds now.
_jit = numba.njit(cache=True, nogil=True)


@_jit
def permuted_csr(indptr, indices, data, new_of_old):
    """``B[new_of_old[k], new_of_old[l]] = A[k, l]`` for a CSR matrix ``A``, rows sorted."""
    n = indptr.shape[0] - 1
    old_of_new = np.empty(n, np.int64)
    for k in range(n):
        old_of_new[new_of_old[k]] = k
    out_ptr = np.empty(n + 1, np.int32)
    out_ptr[0] = 0
    for i in range(n):
        k = old_of_new[i]
        out_ptr[i + 1] = out_ptr[i] + (indptr[k + 1] - indptr[k])
    out_idx = np.empty(out_ptr[n], np.int32)
    out_val = np.empty(out_ptr[n])
    for i in range(n):
        k = old_of_new[i]
        lo = out_ptr[i]
        size = 0
        for w in range(indptr[k], indptr[k + 1]):
            c = new_of_old[indices[w]]
            v = data[w]
            pos = lo + size
            while pos > lo and out_idx[pos - 1] > c:
                out_idx[pos] = out_idx[pos - 1]
                out_val[pos] = out_val[pos - 1]
                pos -= 1
            out_idx[pos] = c
            out_val[pos] = v
            size += 1
    return out_ptr, out_idx, out_val


def factor_arrays(lu, order):
    """``(Lp, Li, Lx, Up, Ui, Ux, perm_r, perm_c)`` of a SuperLU factorisation (of
    ``P A P^T``, the outer permutation folded in)."""
    L, U = lu.L, lu.U
    if not L.has_sorted_indices:
        L.sort_indices()
    if not U.has_sorted_indices:
        U.sort_indices()
    perm_r, perm_c = lu.perm_r.astype(np.int64), lu.perm_c.astype(np.int64)
    if order is not None:
        perm_r, perm_c = perm_r[order], perm_c[order]
    return (L.indptr.astype(np.int64), L.indices.astype(np.int64), L.data,
            U.indptr.astype(np.int64), U.indices.astype(np.int64), U.data, perm_r, perm_c)


@numba.njit(cache=True, inline="always")
def lu_solve_into(factors, b, y, x):
    """``x = A^-1 b`` from SuperLU's factors ``Pr A Pc = L U`` (CSC, sorted)."""
    Lp, Li, Lx, Up, Ui, Ux, perm_r, perm_c = factors
    n = b.shape[0]
    for i in range(n):
        y[perm_r[i]] = b[i]
    for j in range(n):
        yj = y[j]
        for k in range(Lp[j] + 1, Lp[j + 1]):
            y[Li[k]] -= Lx[k] * yj
    for j in range(n - 1, -1, -1):
        last = Up[j + 1] - 1
        yj = y[j] / Ux[last]
        y[j] = yj
        for k in range(Up[j], last):
            y[Ui[k]] -= Ux[k] * yj
    for i in range(n):
        x[i] = y[perm_c[i]]


def precondition(factors, r, y, z):
    """``z = M^-1 r`` for SuperLU's arrays (8) or an ``L D L^T``'s (5); compiled only."""
    raise NotImplementedError


@numba.extending.overload(precondition)
def _precondition(factors, r, y, z):
    if len(factors) == 8:
        return lambda factors, r, y, z: lu_solve_into(factors, r, y, z)
    if ldl_solve_into is not None and len(factors) == 5:
        return lambda factors, r, y, z: ldl_solve_into(factors, r, y, z)
    return None


@_jit
def pcg(indptr, indices, data, factors, b, tol, maxiter, history):
    """Compiled PCG from zero on CSR ``A``, preconditioned by a factor's arrays
    (``Newton``'s ``compiled_cg`` without its truncations); returns ``(x, iterations)``,
    ``history[k]`` the residual norm after ``k`` iterations."""
    n = b.shape[0]
    x = np.zeros(n)
    r = b.copy()
    z = np.empty(n)
    y = np.empty(n)
    d = np.empty(n)
    Ad = np.empty(n)
    precondition(factors, r, y, z)
    rz = 0.0
    for i in range(n):
        d[i] = z[i]
        rz += r[i] * z[i]
    for it in range(1, maxiter + 1):
        dAd = 0.0
        for row in range(n):
            acc = 0.0
            for w in range(indptr[row], indptr[row + 1]):
                acc += data[w] * d[indices[w]]
            Ad[row] = acc
            dAd += d[row] * acc
        step = rz / dAd
        rr = 0.0
        for i in range(n):
            x[i] += step * d[i]
            r[i] -= step * Ad[i]
            rr += r[i] * r[i]
        history[it] = math.sqrt(rr)
        if math.sqrt(rr) <= tol or it == maxiter:
            return x, it
        precondition(factors, r, y, z)
        rz_new = 0.0
        for i in range(n):
            rz_new += r[i] * z[i]
        beta = rz_new / rz
        for i in range(n):
            d[i] = z[i] + beta * d[i]
        rz = rz_new
    return x, maxiter


# ------------------------------------------------------------------ memory
def _fixed_malloc_thresholds():
    """glibc: a fixed mmap threshold (64 KiB) and trimming, so that a case's large blocks
    come from and go back to the system, and its peak shows in the resident set (with
    glibc's dynamic threshold, memory a previous case freed is reused unseen)."""
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 64 * 1024)        # M_MMAP_THRESHOLD
        libc.mallopt(-1, 128 * 1024)       # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


_fixed_malloc_thresholds()


def _status(key):
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def reset_peak():
    """Reset the high-water mark of the resident set; returns the resident set now (bytes)."""
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
    except OSError:
        return None
    return _status("VmRSS:")


def peak_above(base):
    """MB of the resident set's peak since :func:`reset_peak` above ``base``."""
    if base is None:
        return None
    hwm = _status("VmHWM:")
    return None if hwm is None else (hwm - base) / MB


_BASE = [None]      # the resident set when the running case started (measure sets it)


def peak_now():
    """The running case's peak RSS so far (MB above its start); read while its factors live
    (memory freed afterwards may never have raised the high-water mark)."""
    return peak_above(_BASE[0])


# ------------------------------------------------------------------ systems
def _load(path, n):
    data = np.load(path)
    atoms = Atoms(f"X{n}", positions=data["positions"], cell=data["cell"],
                  pbc=(True, True, False))
    atoms.arrays["radius"] = data["radius"].copy()
    atoms.calc = GranularCalculator()
    return atoms


def _save(path, atoms):
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, positions=atoms.positions, cell=atoms.cell.array,
                 radius=atoms.arrays["radius"])


def _relax(atoms, what):
    t0 = time.perf_counter()
    ok = FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=PACKING_FMAX, steps=10**7)
    if not ok:
        raise RuntimeError(f"FIRE did not relax {what}")
    return time.perf_counter() - t0


def packing(n, cache, seed=None):
    """A stable packing of ``n`` discs (cached); returns ``(atoms, seconds to build or 0)``."""
    seed = n if seed is None else seed
    path = None if cache is None else cache / f"packing_N{n}_phi{PHI}_seed{seed}.npz"
    if path is not None and path.exists():
        return _load(path, n), 0.0
    atoms = random_packing(n, PHI, seed=seed)
    atoms.calc = GranularCalculator()
    seconds = _relax(atoms, f"the N = {n} packing")
    _save(path, atoms)
    return atoms, seconds


def affine_step(atoms, strain):
    affine = atoms.copy()
    affine.calc = GranularCalculator()
    apply_shear(affine, strain, atoms.cell.array.copy())
    return affine


def next_step(atoms, cache, seed=None):
    """The next AQS step: ``(affine, relaxed, seconds, strain)``.

    ``affine``: ``atoms`` after a simple-shear step of ``strain``, ``+STRAIN``
    or, if that state's Newton matrix is indefinite (a plastic event ahead),
    ``-STRAIN`` when that one is not; ``relaxed``: the minimum FIRE finds from
    there (cached); ``seconds``: FIRE's time (0 if cached).
    """
    n = len(atoms)
    seed = n if seed is None else seed
    strain = STRAIN
    for trial in (STRAIN, -STRAIN):
        A, _, _, _ = newton_system(affine_step(atoms, trial))
        if negative_pivots(symmetric_lu(csc_view(A))) == 0:
            strain = trial
            break
    affine = affine_step(atoms, strain)
    path = None if cache is None else \
        cache / f"packing_N{n}_phi{PHI}_seed{seed}_shear{strain:g}.npz"
    if path is not None and path.exists():
        return affine, _load(path, n), 0.0, strain
    relaxed = affine.copy()
    relaxed.calc = GranularCalculator()
    seconds = _relax(relaxed, f"the N = {n} packing after the strain step")
    _save(path, relaxed)
    return affine, relaxed, seconds, strain


def newton_system(atoms, pin=None):
    """``(A, b, rattler, pin)`` as ``Newton._newton_step`` assembles ``A`` (CSR, in place on
    the Hessian's arrays); ``b`` the affine shear forces Xi (zero on the rattlers)."""
    n = len(atoms)
    H = atoms.calc.get_hessian(atoms)
    rattler = backbone_rattlers(H.indptr, H.indices, n)
    if pin is None or rattler[pin]:
        blocks = np.where(rattler, -1, np.diff(H.indptr)[0::2])
        pin = int(np.argmax(blocks))
    diagonal = H.diagonal()
    scale = float(diagonal.max(initial=0.0)) or 1.0
    pin_value = 0.5 * float(diagonal[2 * pin] + diagonal[2 * pin + 1]) or scale
    backbone_matrix(H.indptr, H.indices, H.data, rattler, _typical(diagonal, rattler), pin,
                    pin_value)
    keep = ~rattler
    _, _, xi = affine_part(atoms, keep)
    b = np.zeros((n, 2))
    b[keep] = -xi[:, :, 2]
    return H, b.ravel(), rattler, pin


def csc_view(A):
    """The symmetric CSR ``A`` as CSC on the same arrays."""
    return sp.csc_matrix((A.data, A.indices, A.indptr), shape=A.shape)


def pattern_difference(A0, A1):
    """Entries in one pattern and not the other."""
    P0 = sp.csr_matrix((np.ones(A0.nnz), A0.indices, A0.indptr), shape=A0.shape)
    P1 = sp.csr_matrix((np.ones(A1.nnz), A1.indices, A1.indptr), shape=A1.shape)
    return int((P0 - P1).count_nonzero())


class System:
    """One N: ``A0, b0`` at the packing, ``A1, b1`` after the strain step, and what the
    stale and warm cases reuse (prepared untimed)."""

    def __init__(self, atoms, affine, relaxed, strain):
        n = len(atoms)
        self.strain = strain
        self.n = n
        t0 = time.perf_counter()
        self.A0, self.b0, rattler, pin = newton_system(atoms)
        self.assembly_s = time.perf_counter() - t0
        self.rattlers = int(rattler.sum())
        self.pin = pin
        A, _, _, _ = newton_system(affine, pin)
        self.affine_negative_pivots = negative_pivots(symmetric_lu(csc_view(A)))
        self.affine_pattern_changes = pattern_difference(self.A0, A)
        del A
        self.A1, self.b1, rattler1, pin1 = newton_system(relaxed, pin)
        self.rattlers1 = int(rattler1.sum())
        self.pin_kept = pin1 == pin
        self.pattern_changes = pattern_difference(self.A0, self.A1)
        self.pressure = float(-(atoms.get_stress()[0] + atoms.get_stress()[1]) / 2
                              * atoms.cell.array[2, 2])
        self.contacts_per_disc = float((np.diff(self.A0.indptr)[0::2] // 2 - 1)[~rattler].mean())
        lu = symmetric_lu(csc_view(self.A0))
        self.negative_pivots = negative_pivots(lu)
        self.lu0_nnz = int(lu.L.nnz + lu.U.nnz)
        self.order0 = lu.perm_c.astype(np.int64)
        self.factor0 = factor_arrays(lu, None)
        self.x0 = lu.solve(self.b0)
        del lu
        self.ldl0 = None if LDLFactor is None else LDLFactor(self.A0)   # its default method
        self.ml0 = None
        if pyamg is not None:
            self.ml0 = amg_hierarchy(self.A0, "default")
        self.chol0 = None
        if cholmod is not None:
            self.chol0 = cholmod.analyze(csc_view(self.A0), mode="simplicial",
                                         ordering_method="amd")

    def summary(self):
        return {"N": self.n, "rows": self.A0.shape[0], "nnz_A": int(self.A0.nnz),
                "rattlers": self.rattlers, "rattlers_after_step": self.rattlers1,
                "pin_kept": bool(self.pin_kept), "pattern_changes": self.pattern_changes,
                "strain": self.strain, "affine_negative_pivots": self.affine_negative_pivots,
                "affine_pattern_changes": self.affine_pattern_changes,
                "pressure": self.pressure, "contacts_per_backbone_disc": self.contacts_per_disc,
                "negative_pivots": self.negative_pivots, "assembly_s": self.assembly_s,
                "lu0_nnz": self.lu0_nnz}


# ------------------------------------------------------------------ helpers
def residual(A, b, x):
    return float(np.linalg.norm(b - A @ x) / np.linalg.norm(b))


def refined(A, b, solve, x):
    """Iterative refinement of a direct solution until the residual is below RTOL (at most
    5 steps); returns ``(x, steps)``."""
    steps = 0
    while residual(A, b, x) > RTOL and steps < 5:
        x = x + solve(b - A @ x)
        steps += 1
    return x, steps


def scipy_cg(A, b, M, maxiter, x0=None):
    count = [0]

    def callback(_):
        count[0] += 1

    x, info = spla.cg(A, b, x0=x0, rtol=RTOL, atol=0.0, maxiter=maxiter, M=M, callback=callback)
    return x, count[0], info


def lu_mb(lu, size):
    """SuperLU's own storage: its stored entries (8-byte values, 4-byte indices) and its
    column pointers and permutations."""
    return (lu.nnz * 12 + 4 * 4 * (size + 1)) / MB


def arrays_mb(arrays):
    return sum(a.nbytes for a in arrays) / MB


def amg_hierarchy(A, variant):
    B = np.zeros((A.shape[0], 2))
    B[0::2, 0] = 1.0
    B[1::2, 1] = 1.0
    options = {"energy": {"smooth": "energy"}}.get(variant, {})
    return pyamg.smoothed_aggregation_solver(A.tobsr(blocksize=(2, 2)), B=B, symmetry="symmetric",
                                             **options)


def amg_mb(ml):
    total = 0
    for level in ml.levels:
        for name in ("A", "P", "R"):
            M = getattr(level, name, None)
            if M is not None:
                total += M.data.nbytes + M.indices.nbytes + M.indptr.nbytes
    return total / MB


def result(setup, solve, iterations, res, nnz=None, mb=None, note="", converged=None,
           peak="now"):
    if converged is None:
        converged = res <= RTOL * (1 + 1e-6)
    return {"setup_s": setup, "solve_s": solve, "iterations": iterations, "residual": res,
            "nnz": nnz, "factor_mb": mb, "converged": bool(converged), "note": note,
            "peak_rss_mb": peak_now() if peak == "now" else peak}


# ------------------------------------------------------------------ cases
def case_superlu(ordering):
    def run(system):
        A, b = system.A0, system.b0
        t0 = time.perf_counter()
        lu = spla.splu(csc_view(A), permc_spec=ordering)
        t1 = time.perf_counter()
        x, steps = refined(A, b, lu.solve, lu.solve(b))
        t2 = time.perf_counter()
        return result(t1 - t0, t2 - t1, steps, residual(A, b, x), lu.L.nnz + lu.U.nnz,
                      lu_mb(lu, A.shape[0]), f"{steps} refinement steps" if steps else "")
    return run


def _pcg(A, b, arrays, maxiter=50, x0=None, out=None):
    """Compiled PCG to RTOL with a factor's arrays (warm from ``x0``: on the residual);
    ``out`` (a dict) gets the relative residual after each iteration as ``"history"``."""
    norm = float(np.linalg.norm(b))
    tol = RTOL * norm
    history = np.zeros(maxiter + 1)
    r = b if x0 is None else b - A @ x0
    history[0] = float(np.linalg.norm(r))
    dx, iterations = pcg(A.indptr, A.indices, A.data, arrays, r, tol, maxiter, history)
    if out is not None:
        out["history"] = history[:iterations + 1] / norm
    return (dx if x0 is None else x0 + dx), int(iterations)


def iterations_to(history, levels=(1e-1, 1e-3, 1e-6)):
    """``"to 1e-1 / 1e-3 / 1e-6: a / b / c it"`` from a relative-residual history."""
    counts = []
    for level in levels:
        below = np.nonzero(history <= level)[0]
        counts.append(str(int(below[0])) if below.size else ">")
    return "to " + " / ".join(f"{level:g}" for level in levels) + ": " + " / ".join(counts)


def case_package_fresh(system):
    A, b = system.A0, system.b0
    t0 = time.perf_counter()
    lu = symmetric_lu(csc_view(A))
    t1 = time.perf_counter()
    arrays = factor_arrays(lu, None)
    t2 = time.perf_counter()
    negative = negative_pivots(lu)
    x, iterations = _pcg(A, b, arrays)
    t3 = time.perf_counter()
    return result(t2 - t0, t3 - t2, iterations, residual(A, b, x), lu.L.nnz + lu.U.nnz,
                  lu_mb(lu, A.shape[0]) + arrays_mb(arrays),
                  f"splu {t1 - t0:.3g} s + L, U arrays {t2 - t1:.3g} s; "
                  f"{negative} negative pivots")


def case_package_reordered(system):
    A, b, order = system.A1, system.b1, system.order0
    t0 = time.perf_counter()
    ptr, idx, val = permuted_csr(A.indptr, A.indices, A.data, order)
    B = sp.csc_matrix((val, idx, ptr), shape=A.shape)
    lu = spla.splu(B, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    arrays = factor_arrays(lu, order)
    t1 = time.perf_counter()
    x, iterations = _pcg(A, b, arrays)
    t2 = time.perf_counter()
    nnz = lu.L.nnz + lu.U.nnz
    return result(t1 - t0, t2 - t1, iterations, residual(A, b, x), nnz,
                  lu_mb(lu, A.shape[0]) + arrays_mb(arrays),
                  f"on A1 in A0's ordering: fill x{nnz / system.lu0_nnz:.3f} of A0's")


def case_stale_lu(warm):
    def run(system):
        A, b = system.A1, system.b1
        t0 = time.perf_counter()
        out = {}
        x, iterations = _pcg(A, b, system.factor0, 1000, x0=system.x0 if warm else None,
                             out=out)
        t1 = time.perf_counter()
        return result(0.0, t1 - t0, iterations, residual(A, b, x),
                      note="A0's factor on A1" + (", warm from A0's x" if warm else "")
                      + "; " + iterations_to(out["history"]))
    return run


def ldl_mb(factor):
    return sum(a.nbytes for a in factor.arrays) / MB


def _ldl(A, q=None, method=None):
    """``LDLFactor(A, q)``, with ``method`` where this tree's LDLFactor takes one."""
    if method is None:
        return LDLFactor(A, q)
    return LDLFactor(A, q, method=method)


def ldl_methods():
    """The factorisations this tree's LDLFactor offers: [None] (one), or its ``method``s."""
    try:
        parameters = inspect.signature(LDLFactor).parameters
    except (TypeError, ValueError):
        return [None]
    return ["ldl", "superlu"] if "method" in parameters else [None]


def case_ldl_fresh(method):
    def run(system):
        A, b = system.A0, system.b0
        t0 = time.perf_counter()
        factor = _ldl(A, method=method)
        t1 = time.perf_counter()
        x, iterations = _pcg(A, b, factor.arrays)
        t2 = time.perf_counter()
        return result(t1 - t0, t2 - t1, iterations, residual(A, b, x), factor.nnz,
                      ldl_mb(factor), f"strict L; {factor.negative} negative pivots"
                      + (f"; method {factor.method}" if hasattr(factor, "method") else ""))
    return run


def case_ldl_reordered(method):
    def run(system):
        A, b = system.A1, system.b1
        t0 = time.perf_counter()
        factor = _ldl(A, system.ldl0.q, method=method)
        t1 = time.perf_counter()
        x, iterations = _pcg(A, b, factor.arrays)
        t2 = time.perf_counter()
        return result(t1 - t0, t2 - t1, iterations, residual(A, b, x), factor.nnz,
                      ldl_mb(factor), "on A1 in A0's order")
    return run


def case_stale_ldl(warm):
    def run(system):
        A, b = system.A1, system.b1
        t0 = time.perf_counter()
        out = {}
        x, iterations = _pcg(A, b, system.ldl0.arrays, 1000,
                             x0=system.x0 if warm else None, out=out)
        t1 = time.perf_counter()
        return result(0.0, t1 - t0, iterations, residual(A, b, x),
                      note="A0's LDL^T on A1" + (", warm from A0's x" if warm else "")
                      + "; " + iterations_to(out["history"]))
    return run


def case_cholmod(mode, ordering):
    def run(system):
        A, b = system.A0, system.b0
        C = csc_view(A)
        t0 = time.perf_counter()
        factor = cholmod.cholesky(C, mode=mode, ordering_method=ordering)
        t1 = time.perf_counter()
        x, steps = refined(A, b, factor.solve_A, factor.solve_A(b))
        t2 = time.perf_counter()
        peak = peak_now()
        nnz = factor.L().nnz
        return result(t1 - t0, t2 - t1, steps, residual(A, b, x), nnz,
                      (nnz * 12 + 8 * (A.shape[0] + 1)) / MB,
                      "L only (Cholesky)" + (f"; {steps} refinement steps" if steps else ""),
                      peak=peak)
    return run


def case_cholmod_refactor(system):
    A, b = system.A1, system.b1
    t0 = time.perf_counter()
    factor = system.chol0.cholesky(csc_view(A))
    t1 = time.perf_counter()
    x, steps = refined(A, b, factor.solve_A, factor.solve_A(b))
    t2 = time.perf_counter()
    peak = peak_now()
    nnz = factor.L().nnz
    return result(t1 - t0, t2 - t1, steps, residual(A, b, x), nnz,
                  (nnz * 12 + 8 * (A.shape[0] + 1)) / MB,
                  "A1 on A0's symbolic analysis (simplicial AMD)"
                  + (f"; {steps} refinement steps" if steps else ""), peak=peak)


def case_ilu(drop_tol, fill_factor, basic):
    def run(system):
        A, b = system.A0, system.b0
        options = {}
        if basic:
            options = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, drop_rule="basic",
                           options={"SymmetricMode": True})
        t0 = time.perf_counter()
        try:
            ilu = spla.spilu(csc_view(A), drop_tol=drop_tol, fill_factor=fill_factor, **options)
        except RuntimeError as error:
            return result(time.perf_counter() - t0, 0.0, 0, float("nan"), note=f"failed: {error}",
                          converged=False)
        t1 = time.perf_counter()
        M = spla.LinearOperator(A.shape, ilu.solve)
        x, iterations, info = scipy_cg(A, b, M, ILU_MAXITER)
        t2 = time.perf_counter()
        res = residual(A, b, x)
        return result(t1 - t0, t2 - t1, iterations, res, ilu.nnz, lu_mb(ilu, A.shape[0]),
                      f"nnz x{ilu.nnz / system.lu0_nnz:.2f} of the LU's"
                      + ("" if info == 0 else f"; not converged in {ILU_MAXITER}"))
    return run


def case_amg(variant):
    def run(system):
        A, b = system.A0, system.b0
        t0 = time.perf_counter()
        ml = amg_hierarchy(A, variant)
        t1 = time.perf_counter()
        x, iterations, info = scipy_cg(A, b, ml.aspreconditioner(cycle="V"), AMG_MAXITER)
        t2 = time.perf_counter()
        return result(t1 - t0, t2 - t1, iterations, residual(A, b, x), None, amg_mb(ml),
                      f"{len(ml.levels)} levels, operator complexity "
                      f"{ml.operator_complexity():.2f}"
                      + ("" if info == 0 else f"; not converged in {AMG_MAXITER}"))
    return run


def case_amg_stale(warm):
    def run(system):
        A, b = system.A1, system.b1
        t0 = time.perf_counter()
        x, iterations, info = scipy_cg(A, b, system.ml0.aspreconditioner(cycle="V"), AMG_MAXITER,
                                       x0=system.x0 if warm else None)
        t1 = time.perf_counter()
        return result(0.0, t1 - t0, iterations, residual(A, b, x),
                      note="A0's hierarchy on A1" + (", warm from A0's x" if warm else ""))
    return run


def case_jacobi(system):
    A, b = system.A0, system.b0
    t0 = time.perf_counter()
    M = sp.diags(1.0 / A.diagonal()).tocsr()
    t1 = time.perf_counter()
    x, iterations, info = scipy_cg(A, b, M, JACOBI_MAXITER)
    t2 = time.perf_counter()
    return result(t1 - t0, t2 - t1, iterations, residual(A, b, x),
                  note="" if info == 0 else f"not converged in {JACOBI_MAXITER}")


ONLY = []          # --only: substrings of the case names to run (empty: all)


def cases():
    """(name, family, run) in table order (those matching ``--only``)."""
    return [case for case in _all_cases()
            if not ONLY or any(word.lower() in case[0].lower() for word in ONLY)]


def _all_cases():
    out = [
        ("SuperLU MMD_AT_PLUS_A", "direct", case_superlu("MMD_AT_PLUS_A")),
        ("SuperLU COLAMD", "direct", case_superlu("COLAMD")),
        ("package: symmetric_lu + arrays", "direct", case_package_fresh),
        ("package: reused ordering (A1)", "direct", case_package_reordered),
        ("stale LU -> PCG (A1)", "reuse", case_stale_lu(False)),
        ("stale LU -> PCG warm (A1)", "reuse", case_stale_lu(True)),
    ]
    if LDLFactor is not None:
        for method in ldl_methods():
            label = "" if method is None else f" method={method}"
            out += [
                (f"ldl.LDLFactor{label}", "direct", case_ldl_fresh(method)),
                (f"ldl{label}: reused order (A1)", "direct", case_ldl_reordered(method)),
            ]
        out.append(("stale LDL -> PCG (A1)", "reuse", case_stale_ldl(False)))
    if cholmod is not None:
        out += [
            ("CHOLMOD simplicial AMD", "direct", case_cholmod("simplicial", "amd")),
            ("CHOLMOD simplicial METIS", "direct", case_cholmod("simplicial", "metis")),
            ("CHOLMOD supernodal AMD", "direct", case_cholmod("supernodal", "amd")),
            ("CHOLMOD supernodal METIS", "direct", case_cholmod("supernodal", "metis")),
            ("CHOLMOD refactor (A1)", "reuse", case_cholmod_refactor),
        ]
    out += [
        ("ILU-PCG scipy defaults", "iterative", case_ilu(1e-4, 10, False)),
        ("ILU-PCG basic 1e-2", "iterative", case_ilu(1e-2, 10, True)),
        ("ILU-PCG basic 1e-3", "iterative", case_ilu(1e-3, 10, True)),
    ]
    if pyamg is not None:
        out += [
            ("AMG-PCG SA", "iterative", case_amg("default")),
            ("AMG-PCG SA energy", "iterative", case_amg("energy")),
            ("stale AMG -> PCG (A1)", "reuse", case_amg_stale(False)),
            ("stale AMG -> PCG warm (A1)", "reuse", case_amg_stale(True)),
        ]
    out.append(("Jacobi-PCG", "iterative", case_jacobi))
    return out


# ------------------------------------------------------------------ driver
def measure(system, repeats, log):
    """Every case ``repeats`` times, interleaved; returns name -> summary."""
    skipped = {name: reason for name, (limit, reason) in MAX_N.items() if system.n > limit}
    runs = {name: [] for name, _, _ in cases()}
    peaks = {name: [] for name, _, _ in cases()}
    for repeat in range(repeats):
        for name, _, run in cases():
            if name in skipped:
                continue
            if system.n >= 4096:           # ~0.1 s a call: only where memory matters
                gc.collect()
            _BASE[0] = reset_peak()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out = run(system)
            peaks[name].append(out["peak_rss_mb"])
            runs[name].append(out)
            log(f"  N={system.n} repeat {repeat + 1}/{repeats} {name}: "
                f"{out['setup_s'] + out['solve_s']:.4g} s, {out['iterations']} it, "
                f"res {out['residual']:.1e}")
    summary = {}
    for name, family, _ in cases():
        if name in skipped:
            summary[name] = {"family": family, "skipped": f"skipped above N = "
                             f"{MAX_N[name][0]}: {skipped[name]}"}
            continue
        rs = runs[name]
        entry = {"family": family}
        for key in ("setup_s", "solve_s"):
            values = [r[key] for r in rs]
            entry[key] = {"median": statistics.median(values), "min": min(values),
                          "max": max(values), "values": values}
        totals = [r["setup_s"] + r["solve_s"] for r in rs]
        entry["total_s"] = {"median": statistics.median(totals), "min": min(totals),
                            "max": max(totals), "values": totals}
        last = rs[-1]
        for key in ("iterations", "residual", "nnz", "factor_mb", "converged", "note"):
            entry[key] = last[key]
        known = [p for p in peaks[name] if p is not None]
        entry["peak_rss_mb"] = max(known) if known else None
        summary[name] = entry
    return summary


def fmt_time(t):
    m, lo, hi = t["median"], t["min"], t["max"]
    if m == 0.0 and hi == 0.0:
        return "-"
    if len(t["values"]) == 1:
        return f"{m:.3g}"
    return f"{m:.3g} ({lo:.3g}..{hi:.3g})"


def table(system_summary, results):
    s = system_summary
    lines = [f"**N = {s['N']}**: {s['rows']} rows, nnz(A) = {s['nnz_A']}, "
             f"{s['rattlers']} rattlers, z = {s['contacts_per_backbone_disc']:.2f}, "
             f"p = {s['pressure']:.3g}, {s['negative_pivots']} negative pivots, "
             f"assembly {s['assembly_s'] * 1e3:.3g} ms. The strain step {s['strain']:g} changes "
             f"{s['affine_pattern_changes']} entries of the pattern (affine; "
             f"{s['affine_negative_pivots']} negative pivots there), "
             f"{s['pattern_changes']} once relaxed (A1)",
             "",
             "| solver | setup s | solve s | total s | it. | nnz | factor MB | peak RSS MB "
             "| residual | note |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for name, r in results.items():
        if "skipped" in r:
            lines.append(f"| {name} | | | | | | | | | {r['skipped']} |")
            continue
        nnz = "" if r["nnz"] is None else f"{r['nnz'] / 1e6:.3g}M"
        mb = "" if r["factor_mb"] is None else f"{r['factor_mb']:.3g}"
        peak = "" if r["peak_rss_mb"] is None else f"{r['peak_rss_mb']:.3g}"
        mark = "" if r["converged"] else " **x**"
        lines.append(f"| {name} | {fmt_time(r['setup_s'])} | {fmt_time(r['solve_s'])} | "
                     f"{fmt_time(r['total_s'])} | {r['iterations']} | {nnz} | {mb} | {peak} | "
                     f"{r['residual']:.1e}{mark} | {r['note']} |")
    return "\n".join(lines)


SUMMARY_ROWS = ("package: symmetric_lu + arrays", "package: reused ordering (A1)",
                "stale LU -> PCG (A1)", "ldl.LDLFactor (disc MMD)",
                "ldl.LDLFactor", "ldl.LDLFactor method=ldl", "ldl.LDLFactor method=superlu",
                "CHOLMOD simplicial AMD", "CHOLMOD supernodal METIS", "CHOLMOD refactor (A1)",
                "ILU-PCG basic 1e-3", "AMG-PCG SA energy", "stale AMG -> PCG warm (A1)",
                "Jacobi-PCG")
MEMORY_ROWS = ("package: symmetric_lu + arrays", "ldl.LDLFactor (disc MMD)",
               "ldl.LDLFactor", "ldl.LDLFactor method=ldl", "ldl.LDLFactor method=superlu",
               "CHOLMOD supernodal METIS")


def summary_table(everything):
    sizes = [entry["system"]["N"] for entry in everything]
    lines = ["| total s (median) | " + " | ".join(f"N = {n}" for n in sizes) + " |",
             "|---|" + "---:|" * len(sizes)]
    for name in SUMMARY_ROWS:
        cells = []
        for entry in everything:
            r = entry["results"].get(name)
            if r is None or "skipped" in r:
                cells.append("")
                continue
            cell = f"{r['total_s']['median']:.3g}"
            if r["iterations"] and r["family"] != "direct":
                cell += f" ({r['iterations']} it)"
            if not r["converged"]:
                cell += " x"
            cells.append(cell)
        if any(cells):
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for name in MEMORY_ROWS:
        cells = []
        for entry in everything:
            r = entry["results"].get(name)
            if r is None or "skipped" in r:
                cells.append("")
                continue
            peak = r["peak_rss_mb"]
            cells.append(f"{r['factor_mb']:.3g} / {peak:.3g}" if peak is not None
                         else f"{r['factor_mb']:.3g}")
        if any(cells):
            lines.append(f"| {name}: factor MB / peak RSS MB | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def git_commit():
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine():
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next(line.split(":", 1)[1].strip() for line in handle
                       if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    memory = _status("VmRSS:") and os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return {"cpu": cpu, "cores": len(os.sched_getaffinity(0)),
            "memory_gib": round(memory / 2**30, 1) if memory else None,
            "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__,
            "pyamg": getattr(pyamg, "__version__", None),
            "scikit-sparse": _sksparse_version(),
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}


def _sksparse_version():
    if cholmod is None:
        return None
    try:
        from importlib.metadata import version
        return version("scikit-sparse")
    except Exception:        # noqa: BLE001 - a version string is only a label here
        return "?"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)),
                        help="comma-separated N (default 1024,4096,16384,65536)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true",
                        help="N = 256, one repeat, no warm-up pass (a check that it runs)")
    parser.add_argument("--json", type=Path, help="write everything measured here")
    parser.add_argument("--cache", type=Path, default=Path("/tmp/ase_granular_linalg"),
                        help="packings cached here ('' : none)")
    parser.add_argument("--quiet", action="store_true", help="no per-case progress on stderr")
    parser.add_argument("--report", type=Path,
                        help="re-print the tables of a --json file and exit")
    parser.add_argument("--only", default="",
                        help="comma list of substrings of case names: run just those")
    args = parser.parse_args(argv)
    if args.report:
        saved = json.loads(args.report.read_text())
        print_tables(saved["sizes"], saved["machine"], saved["commit"], saved["command"],
                     saved["repeats"])
        return 0
    sizes = [256] if args.smoke else [int(s) for s in args.sizes.split(",") if s]
    repeats = 1 if args.smoke else args.repeats
    commit = git_commit()               # at the start: others may commit during a long run
    cache = args.cache if str(args.cache) else None
    ONLY[:] = [word for word in args.only.split(",") if word]

    def log(message):
        if not args.quiet:
            print(message, file=sys.stderr, flush=True)

    for message in (LDL, PYAMG, CHOLMOD):
        if message:
            print(message, file=sys.stderr)
    if not args.smoke:                 # compile and import everything before any timing
        warm, _ = packing(64, None, seed=1)
        affine, relaxed, _, strain = next_step(warm, None, seed=1)
        measure(System(warm, affine, relaxed, strain), 1, lambda message: None)

    everything = []
    for n in sizes:
        atoms, built = packing(n, cache)
        if built:
            log(f"N={n}: packing relaxed in {built:.1f} s")
        affine, relaxed, relaxed_s, strain = next_step(atoms, cache)
        if relaxed_s:
            log(f"N={n}: strain step {strain:g} relaxed in {relaxed_s:.1f} s")
        system = System(atoms, affine, relaxed, strain)
        results = measure(system, repeats, log)
        everything.append({"system": system.summary(), "packing_s": built, "results": results})
        del system
        gc.collect()

    command = "python benchmarks/linalg.py " + " ".join(sys.argv[1:] if argv is None else argv)
    stamp = machine()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": stamp, "commit": commit,
                                         "command": command.strip(), "repeats": repeats,
                                         "rtol": RTOL, "strain": STRAIN, "phi": PHI,
                                         "sizes": everything}, indent=1))
    print_tables(everything, stamp, commit, command.strip(), repeats)
    return 0


def print_tables(everything, stamp, commit, command, repeats):
    print(f"commit {commit}; {stamp['cpu']}, {stamp['cores']} cores (shared), "
          f"{stamp['memory_gib']} GiB; Python {stamp['python']}, numpy {stamp['numpy']}, "
          f"scipy {stamp['scipy']}, pyamg {stamp['pyamg']}, scikit-sparse "
          f"{stamp['scikit-sparse']}; BLAS threads {stamp['blas_threads']}; "
          f"`{command}`; median of {repeats} (min..max)")
    print()
    print(summary_table(everything))
    for entry in everything:
        print()
        print(table(entry["system"], entry["results"]))


if __name__ == "__main__":
    sys.exit(main())
