"""Why the Hessian assembly keeps its sorting network: the package's kernel against COO + scipy.

    python -m benchmarks assembly                    # N = 1024 and 16384, 5 rounds of 30 calls
    python -m benchmarks assembly --sizes 1024 --rounds 3
    python -m benchmarks assembly --smoke            # N = 64, 1 round of 2 calls

The simpler assembly the package does not use, written here to be measured:
one compiled loop over the calculator's pair view emitting scalar COO
triplets in user numbering (8 per contact, 4 per diagonal block; the
contact stiffness by the package's own ``hessian.contact_stiffness``), then
``scipy.sparse.coo_matrix(...).tocsr()`` (which sums the repeated entries).
Against
``hessian.hessian_matrix`` (the gather in spatial order, each row sorted by a
fixed network), on relaxed packings (``random_packing(N, 0.9, seed=1)``, the
package FIRE to max |F| < 1e-6).

First the matrices are compared (``ndim`` 2 and 3: the same ``indices``,
``indptr``, and data bit for bit or the largest difference).  Then, per
round, ``--calls`` calls of each variant, interleaved call by call (the
order alternating), each after an untimed nudge of the positions by 1e-13
and an untimed ``pair_view`` (so that no cache answers and the list check
falls on neither); per variant the round's median.  The COO variant's two
parts (the compiled triplets, scipy's conversion) are timed apart within
its calls.  Printed per N: the rounds' medians (range), the best call, and
the ratio to the package's kernel per round.  Nothing asserts on a time.
"""
import statistics
import time

import numpy as np
import scipy.sparse

from ase_granular import random_packing
from ase_granular.hessian import contact_stiffness, disc_index, hessian_matrix
from ase_granular.jit import jit
from ase_granular.kernels import pair_vector
from ase_granular.optimize import FIRE

from .study import Study
from .systems import with_calculator

VARIANTS = ("kernel", "COO + scipy")


@jit
def _stiffness(pairs, p, index):
    """``(user block of i, of j, internal i, j, kxx, kxy, kyy)`` of listed pair ``p``
    (the blocks -1: no contribution)."""
    order = pairs.order_n
    i, j, dx, dy = pair_vector(pairs, p)
    bi = index[order[i]]
    bj = index[order[j]]
    if i == j or bi < 0 or bj < 0:
        return -1, -1, i, j, 0.0, 0.0, 0.0
    d, phi1, phi2 = contact_stiffness(pairs.overlap_p, False, p, dx, dy,
                                      pairs.radius_n[i] + pairs.radius_n[j], pairs.k, pairs.alpha)
    if d < 0.0:
        return -1, -1, i, j, 0.0, 0.0, 0.0
    inv = 1.0 / d                          # as hessian_csr computes them, to the bit
    nx = dx * inv
    ny = dy * inv
    ct = phi1 * inv
    return (bi, bj, i, j, phi2 * nx * nx + ct * ny * ny, (phi2 - ct) * nx * ny,
            phi2 * ny * ny + ct * nx * nx)


@jit
def coo_triplets(pairs, index, ndim):
    """``(rows, cols, values)``: 8 scalar triplets per contact, 4 per diagonal block."""
    order = pairs.order_n
    n = order.shape[0]
    m = pairs.i_p.shape[0]
    rows = np.empty(8 * m + 4 * n, np.int32)
    cols = np.empty(8 * m + 4 * n, np.int32)
    vals = np.empty(8 * m + 4 * n)
    diag = np.zeros((n, 3))
    c = 0
    for p in range(m):
        bi, bj, i, j, kxx, kxy, kyy = _stiffness(pairs, p, index)
        if bi < 0:
            continue
        diag[i, 0] += kxx
        diag[i, 1] += kxy
        diag[i, 2] += kyy
        diag[j, 0] += kxx
        diag[j, 1] += kxy
        diag[j, 2] += kyy
        for r, s in ((bi, bj), (bj, bi)):
            for a, b, v in ((0, 0, kxx), (0, 1, kxy), (1, 0, kxy), (1, 1, kyy)):
                rows[c] = ndim * r + a
                cols[c] = ndim * s + b
                vals[c] = -v
                c += 1
    for t in range(n):
        q = index[order[t]]
        if q < 0:
            continue
        for a, b, v in ((0, 0, diag[t, 0]), (0, 1, diag[t, 1]), (1, 0, diag[t, 1]),
                        (1, 1, diag[t, 2])):
            rows[c] = ndim * q + a
            cols[c] = ndim * q + b
            vals[c] = v
            c += 1
    return rows[:c], cols[:c], vals[:c]


def coo_hessian(calc, atoms, ndim=2, parts=None):
    """The Hessian by COO triplets and scipy (``parts``: a dict, the two parts' seconds added)."""
    pairs = calc.pair_view(atoms)
    index, kept = disc_index(len(atoms))
    t0 = time.perf_counter()
    rows, cols, vals = coo_triplets(pairs, index, ndim)
    t1 = time.perf_counter()
    size = ndim * len(kept)
    out = scipy.sparse.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsr()
    if parts is not None:
        parts["triplets"] = parts.get("triplets", 0.0) + t1 - t0
        parts["scipy"] = parts.get("scipy", 0.0) + time.perf_counter() - t1
    return out


def agreement(calc, atoms):
    """Per ndim: same indices and indptr, data bit for bit, the largest difference."""
    out = {}
    for ndim in (2, 3):
        a = hessian_matrix(calc, atoms, ndim=ndim)
        for name, b in {"COO + scipy": coo_hessian(calc, atoms, ndim)}.items():
            b.sort_indices()
            same = (np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices))
            out[f"{name}, ndim {ndim}"] = {
                "same_pattern": bool(same),
                "bitwise": bool(same and np.array_equal(a.data, b.data)),
                "max_abs_diff": float(abs(a - b).max()), "nnz": int(a.nnz)}
    return out


def measure(n, rounds, calls):
    atoms = with_calculator(random_packing(n, 0.9, seed=1))
    assert FIRE(atoms, logfile=None).run(fmax=1e-6, steps=10 ** 7)
    calc = atoms.calc
    start = atoms.positions.copy()
    parts = {}
    work = {"kernel": lambda: hessian_matrix(calc, atoms),
            "COO + scipy": lambda: coo_hessian(calc, atoms, parts=parts)}
    for fn in work.values():
        fn()                                           # compiled, untimed
    same = agreement(calc, atoms)
    seconds = {name: [[] for _ in range(rounds)] for name in VARIANTS}
    split = [[] for _ in range(rounds)]
    count = 0
    for r in range(rounds):
        for _ in range(calls):
            for name in (VARIANTS if count % 2 == 0 else VARIANTS[::-1]):
                count += 1
                positions = start.copy()
                positions[:, 0] += 1e-13 * (count % 7 + 1)
                atoms.positions = positions
                calc.pair_view(atoms)                  # the list check, untimed
                parts.clear()
                t0 = time.perf_counter()
                work[name]()
                seconds[name][r].append(time.perf_counter() - t0)
                if name == "COO + scipy":
                    split[r].append(dict(parts))
    return {"n": n, "agreement": same, "seconds": seconds, "coo_parts": split,
            "triplets": int(len(coo_triplets(calc.pair_view(atoms), disc_index(n)[0], 2)[0]))}


class Assembly(Study):
    """The comparison of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--sizes", default="1024,16384", help="comma-separated N")
        parser.add_argument("--rounds", type=int, default=5)
        parser.add_argument("--calls", type=int, default=30, help="calls of each, a round")

    @classmethod
    def smoke(cls, options):
        """N = 64, one round of 2 calls."""
        options.sizes, options.rounds, options.calls = "64", 1, 2

    def run(self):
        o = self.options
        out = []
        for n in [int(s) for s in o.sizes.split(",") if s]:
            out.append(measure(n, o.rounds, o.calls))
            self.log(f"N = {n} done")
        return {"rounds": o.rounds, "calls": o.calls, "sizes": out}

    def report(self, results):
        lines = [f"Hessian assembly, {results['rounds']} rounds of {results['calls']} calls "
                 f"each, interleaved; ms, the rounds' medians (range) [best call]", "",
                 "| N | triplets | " + " | ".join(VARIANTS) + " | COO: triplets / scipy | "
                 "COO / kernel |", "|---:|---:|" + "---|" * len(VARIANTS) + "---|---:|"]
        for entry in results["sizes"]:
            med = {name: [statistics.median(r) for r in entry["seconds"][name]]
                   for name in VARIANTS}
            cells = [f"{1e3 * statistics.median(med[v]):.3g} ({1e3 * min(med[v]):.3g}-"
                     f"{1e3 * max(med[v]):.3g}) [{1e3 * min(map(min, entry['seconds'][v])):.3g}]"
                     for v in VARIANTS]
            parts = [p for r in entry["coo_parts"] for p in r]
            split = (f"{1e3 * statistics.median(p['triplets'] for p in parts):.3g} / "
                     f"{1e3 * statistics.median(p['scipy'] for p in parts):.3g}")

            def ratio(v):
                rs = [a / b for a, b in zip(med[v], med["kernel"])]
                return f"{min(rs):.2f}-{max(rs):.2f}"
            lines.append(f"| {entry['n']} | {entry['triplets']:,} | " + " | ".join(cells)
                         + f" | {split} | {ratio('COO + scipy')} |")
        lines += ["", "| N | against the kernel | same indices, indptr | data bit for bit | "
                      "max abs diff |", "|---:|---|---|---|---:|"]
        for entry in results["sizes"]:
            for name, a in entry["agreement"].items():
                lines.append(f"| {entry['n']} | {name} | {a['same_pattern']} | {a['bitwise']} "
                             f"| {a['max_abs_diff']:.1e} |")
        return "\n".join(lines)


STUDY = Assembly
