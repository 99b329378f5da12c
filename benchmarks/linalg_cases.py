"""The systems and the cases of the ``linalg`` study (its docstring says what each measures).

The backbone Newton matrices of a stable packing and of the next AQS step,
assembled through the package's public rooms (``ase_granular.backbone``,
``ase_granular.linalg``), and one function per case, each returning the
case's figures (:func:`result`); the peak resident set of a case is read
through ``/proc/self`` (:func:`reset_peak`, :func:`peak_now`).
"""
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ase_granular import GranularCalculator, random_packing
from ase_granular.backbone import backbone_system, rattlers
from ase_granular.cell import apply_shear
from ase_granular.elasticity import affine_part
from ase_granular.linalg import cg, factorise
from ase_granular.optimize import FIRE, fire_parameters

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
STALE_MAXITER = 1000
METHODS = ("auto", "ldl", "superlu")
MB = 1e6
#: cases too slow to repeat above some N (measured once in a trial run, quoted in the table)
MAX_N = {"SuperLU MMD_AT_PLUS_A": (4096, "partial pivoting leaves the symmetric structure: "
                                         "108 s at N = 16384 in a trial run")}


# ------------------------------------------------------------------ memory
def fixed_malloc_thresholds():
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


BASE = [None]      # the resident set when the running case started (measure sets it)


def peak_now():
    """The running case's peak RSS so far (MB above its start); read while its factors live
    (memory freed afterwards may never have raised the high-water mark)."""
    return peak_above(BASE[0])


# ------------------------------------------------------------------ systems
def _load(path, n):
    data = np.load(path)
    atoms = random_packing(n, PHI)            # the package's kind of Atoms, then the saved state
    atoms.set_cell(data["cell"])
    atoms.set_positions(data["positions"])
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
        if factorise(A).positive_definite:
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


def newton_system(atoms, pin=-1):
    """``(A, b, rattler, pin)``: the backbone Newton matrix as ``Newton`` assembles it
    (``backbone.backbone_system``, in place on the Hessian's CSR arrays; ``pin`` kept while
    in the backbone) and ``b`` the affine shear forces Xi (zero on the rattlers)."""
    n = len(atoms)
    rattler = rattlers(atoms.calc.pair_view(atoms))
    H = atoms.calc.get_hessian(atoms)
    pin, _ = backbone_system(H, rattler, pin)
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
        self.affine_negative_pivots = factorise(A).negative
        self.affine_pattern_changes = pattern_difference(self.A0, A)
        del A
        self.A1, self.b1, rattler1, pin1 = newton_system(relaxed, pin)
        self.rattlers1 = int(rattler1.sum())
        self.pin_kept = pin1 == pin
        self.pattern_changes = pattern_difference(self.A0, self.A1)
        stress = atoms.get_stress()
        self.pressure = float(-(stress[0] + stress[1]) / 2 * atoms.cell.array[2, 2])
        self.contacts_per_disc = float((np.diff(self.A0.indptr)[0::2] // 2 - 1)[~rattler].mean())
        self.factor0 = factorise(self.A0)
        self.negative_pivots = self.factor0.negative
        self.factor0_nnz = self.factor0.nnz
        self.x0 = self.factor0.solve(self.b0)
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
                "factor0_nnz": self.factor0_nnz}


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
def factor_mb(factor):
    return sum(a.nbytes for a in factor.arrays) / MB


def package_cg(A, b, factor, maxiter=50, x0=None):
    """``linalg.cg`` to RTOL preconditioned by ``factor`` (warm from ``x0``: on the
    residual); ``(x, iterations, status)``."""
    r = b if x0 is None else b - A @ x0
    atol = RTOL * float(np.linalg.norm(b))
    dx, status, iterations = cg(A, r, rtol=0.0, atol=atol, maxiter=maxiter, M=factor)
    return (dx if x0 is None else x0 + dx), iterations, status


def case_factorise(method, kept_order=False):
    """``factorise`` of A0 fresh, or of A1 in A0's order (``kept_order``), then ``cg``."""
    def run(system):
        A, b = (system.A1, system.b1) if kept_order else (system.A0, system.b0)
        t0 = time.perf_counter()
        factor = factorise(A, system.factor0.q if kept_order else None, method=method)
        t1 = time.perf_counter()
        x, iterations, _ = package_cg(A, b, factor)
        t2 = time.perf_counter()
        note = (f"on A1 in A0's order: fill x{factor.nnz / system.factor0_nnz:.3f} of A0's"
                if kept_order else f"strict L; {factor.negative} negative pivots")
        return result(t1 - t0, t2 - t1, iterations, residual(A, b, x), factor.nnz,
                      factor_mb(factor), f"{note}; method {factor.method}")
    return run


def case_stale_factor(warm):
    def run(system):
        A, b = system.A1, system.b1
        t0 = time.perf_counter()
        x, iterations, _ = package_cg(A, b, system.factor0, STALE_MAXITER,
                                      x0=system.x0 if warm else None)
        t1 = time.perf_counter()
        return result(0.0, t1 - t0, iterations, residual(A, b, x),
                      note="A0's factor on A1" + (", warm from A0's x" if warm else ""))
    return run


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
                      f"L + U: x{ilu.nnz / system.factor0_nnz:.2f} the package factor's L"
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
    ]
    for method in METHODS:
        label = "" if method == "auto" else f" method={method}"
        out += [(f"linalg.factorise{label}", "direct", case_factorise(method)),
                (f"factorise{label} in A0's order (A1)", "direct",
                 case_factorise(method, kept_order=True))]
    out += [("stale factor -> cg (A1)", "reuse", case_stale_factor(False)),
            ("stale factor -> cg warm (A1)", "reuse", case_stale_factor(True))]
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
