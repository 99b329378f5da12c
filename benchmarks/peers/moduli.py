"""Elastic moduli beside JAX-MD's ``athermal_moduli``: agreement and time, in one sitting.

    python -m benchmarks moduli_peers --jaxmd-python <venvs>/jaxmd/bin/python
    python -m benchmarks moduli_peers --rounds 1          # ours alone
    python -m benchmarks moduli_peers --smoke             # N = 64, one round, no JAX-MD

The jammed packing of the AQS studies (``systems.jammed(--n)``: N = 1024,
p = 1e-3, FIRE to max |F_i| < 1e-12, wrapped), written once to the peers'
configuration file.

Ours: ``elastic_constants(atoms)`` on a fresh calculator (list build,
rattlers, affine terms, Hessian, factorisation, solve), the warm median of
``--repeats`` calls in this process, and the first call in a fresh Python
process (numba's on-disk cache loaded, as a user's first call; the imports
timed apart).  JAX-MD (``jaxmd_peer.py moduli``):
``jit(athermal_moduli(E_fn, check_convergence=True))`` with its defaults and
with ``cg_tol=1e-12``, its first call (trace, compile, run) and the warm
median of ``--repeats`` calls.  ``--rounds`` rounds, the order rotated.

The conventions differ.  Ours: ``energy_tensor = (1/A) d2E / d eta2``
(Lagrangian strain eta, discs relaxed, rattlers removed) and the backbone's
Cauchy stress ``sigma`` (ASE's sign); ``voigt`` the Wallace stress-strain
coefficients (``G = C66``).  JAX-MD's ``C_ijkl = (1/V0) d2U / d eps_ij
d eps_kl`` for the deformation ``I + eps`` (a linear symmetric strain), so

    C_jax = C_eta + (d_ik s_jl + d_il s_jk + d_jk s_il + d_jl s_ik) / 4

(:func:`jax_convention`): ``cxxxx = C_eta,xxxx + s_xx``, ``cxyxy =
C_eta,xyxy + (s_xx + s_yy)/4``, ``cxxxy = C_eta,xxxy + s_xy/2``, ``cxxyy``
unchanged.  Its ``extract_isotropic_moduli``: ``B = (cxxxx + cyyyy +
2 cxxyy)/4``, ``G = (4 cxyxy + cxxxx + cyyyy - 2 cxxyy)/8`` (the angle
average).  Printed: every independent component and B, G, ours converted
against JAX-MD's, the relative differences; JAX-MD's tensor converted back
to ours (``G = C66``, ``B``); the times.  Nothing asserts on a time.
"""
import json
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ase_granular import elastic_constants
from ase_granular.elasticity import stress_strain_tensor, tensor_to_voigt

from ..study import ROOT, Study
from ..systems import copy_of, jammed
from . import rotated, run_peer, write_config

COMPONENTS = (("cxxxx", (0, 0, 0, 0)), ("cyyyy", (1, 1, 1, 1)), ("cxxyy", (0, 0, 1, 1)),
              ("cxyxy", (0, 1, 0, 1)), ("cxxxy", (0, 0, 0, 1)), ("cyyxy", (1, 1, 0, 1)))

#: ours' first call in a fresh process: imports, then two calls on fresh calculators
FIRST_CALL = """
import json, pickle, sys, time
t0 = time.perf_counter()
from ase_granular import GranularCalculator, elastic_constants
t1 = time.perf_counter()
atoms, k, alpha = pickle.load(open(sys.argv[1], "rb"))
times = []
for _ in range(2):
    a = atoms.copy()
    a.calc = GranularCalculator(k=k, alpha=alpha)
    t = time.perf_counter()
    elastic_constants(a)
    times.append(time.perf_counter() - t)
print(json.dumps({"import_s": t1 - t0, "first_call_s": times[0], "second_call_s": times[1]}))
"""


def linear_strain_shift(sigma):
    """``(d_ik s_jl + d_il s_jk + d_jk s_il + d_jl s_ik) / 4``: JAX-MD's C minus ours' C_eta."""
    I, s = np.eye(2), np.asarray(sigma)
    return 0.25 * (np.einsum("ik,jl->ijkl", I, s) + np.einsum("il,jk->ijkl", I, s)
                   + np.einsum("jk,il->ijkl", I, s) + np.einsum("jl,ik->ijkl", I, s))


def jax_convention(energy_tensor, sigma):
    """Ours' ``energy_tensor`` (Lagrangian strain) in JAX-MD's convention (module docstring)."""
    return np.asarray(energy_tensor) + linear_strain_shift(sigma)


def ours_from_jax(C, sigma):
    """JAX-MD's tensor in ours' Wallace convention (``ElasticConstants.voigt``)."""
    return tensor_to_voigt(stress_strain_tensor(np.asarray(C) - linear_strain_shift(sigma),
                                                np.asarray(sigma)))


def isotropic(C):
    """JAX-MD's ``extract_isotropic_moduli`` of a tensor: ``(B, G)``."""
    xxxx, yyyy, xyxy, xxyy = C[0, 0, 0, 0], C[1, 1, 1, 1], C[0, 1, 0, 1], C[0, 0, 1, 1]
    return (xxxx + yyyy + 2 * xxyy) / 4, (4 * xyxy + xxxx + yyyy - 2 * xxyy) / 8


def ours_warm(base, repeats):
    walls = []
    for _ in range(repeats):
        atoms = copy_of(base)
        t0 = time.perf_counter()
        ec = elastic_constants(atoms)
        walls.append(time.perf_counter() - t0)
    return ec, walls


def ours_first_call(pickled):
    done = subprocess.run([sys.executable, "-c", FIRST_CALL, str(pickled)], cwd=ROOT,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


class ModuliPeers(Study):
    """The rounds of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--jaxmd-python", help="python of a venv with jax-md")
        parser.add_argument("--n", type=int, default=1024)
        parser.add_argument("--rounds", type=int, default=2)
        parser.add_argument("--repeats", type=int, default=5,
                            help="warm calls behind each median")

    @classmethod
    def smoke(cls, options):
        """N = 64, one round, two repeats; JAX-MD left out."""
        options.n, options.rounds, options.repeats, options.jaxmd_python = 64, 1, 2, None

    def setup(self):
        self.base = jammed(self.options.n)
        self.folder = tempfile.TemporaryDirectory()
        folder = Path(self.folder.name)
        self.config = write_config(folder / "jammed.npz", self.base, by="moduli_peers")
        self.pickled = folder / "jammed.pickle"
        params = self.base.calc.parameters
        atoms = self.base.copy()
        with open(self.pickled, "wb") as f:
            pickle.dump((atoms, params["k"], params["alpha"]), f)
        elastic_constants(copy_of(self.base))                  # compiled paths, untimed

    def run(self):
        o = self.options
        methods = ["ours", "ours fresh process"] + (["JAX-MD"] if o.jaxmd_python else [])
        runs = {m: [] for m in methods}
        ec = None
        for r in range(o.rounds):
            for method in rotated(methods, r):
                if method == "ours":
                    ec, walls = ours_warm(self.base, o.repeats)
                    runs[method].append({"wall_s": statistics.median(walls),
                                         "wall_s_all": walls})
                elif method == "ours fresh process":
                    runs[method].append(ours_first_call(self.pickled))
                else:
                    answer = run_peer(o.jaxmd_python, "jaxmd", "moduli", self.config,
                                      "--repeats", o.repeats)
                    runs[method].append(answer)
                self.log(f"round {r + 1}: {method} done")
        self.folder.cleanup()
        out = {"n": o.n, "rounds": o.rounds, "repeats": o.repeats, "runs": runs,
               "ours": {"energy_tensor": ec.energy_tensor, "sigma": ec.sigma,
                        "voigt": ec.voigt, "moduli": ec.as_dict()}}
        return json.loads(json.dumps(out, default=lambda a: np.asarray(a).tolist()))

    def report(self, results):
        ours = results["ours"]
        sigma = np.array(ours["sigma"])
        pred = jax_convention(np.array(ours["energy_tensor"]), sigma)
        m = ours["moduli"]
        lines = [f"Elastic moduli of the jammed packing, N = {results['n']}, p = "
                 f"{m['pressure']:.4e}, {m['n_rattlers']} rattlers; {results['rounds']} rounds "
                 f"of {results['repeats']} warm calls"]
        jax_runs = results["runs"].get("JAX-MD")
        if jax_runs:
            labels = list(jax_runs[0]["runs"])
            tensors = {k: np.array(jax_runs[0]["runs"][k]["C"]) for k in labels}
            lines += ["", "| quantity | ours, in JAX-MD's convention | " +
                      " | ".join(f"JAX-MD {k} | rel. diff" for k in labels) + " |",
                      "|---|---:|" + "---:|---:|" * len(labels)]
            rows = [(name, pred[ix], {k: C[ix] for k, C in tensors.items()})
                    for name, ix in COMPONENTS]
            rows += [(label, isotropic(pred)[i], {k: isotropic(C)[i] for k, C in tensors.items()})
                     for i, label in enumerate(("B (JAX-MD's isotropic)",
                                                "G (JAX-MD's angle average)"))]
            for name, a, others in rows:
                lines.append(f"| {name} | {a:.10f} | " + " | ".join(
                    f"{others[k]:.10f} | {abs(others[k] - a) / abs(a):.1e}" for k in labels) + " |")
            back = ours_from_jax(tensors[labels[-1]], sigma)
            lines += ["", f"In ours' convention (Wallace), JAX-MD {labels[-1]} converted back: "
                      f"G = C66 {back[2, 2]:.10f} against ours {m['G']:.10f} (rel. "
                      f"{abs(back[2, 2] - m['G']) / abs(m['G']):.1e}); B "
                      f"{0.25 * (back[0, 0] + back[1, 1] + back[0, 1] + back[1, 0]):.10f} "
                      f"against {m['B']:.10f}",
                      "converged: " + ", ".join(
                          f"{k} {all(r['runs'][k]['converged'] for r in jax_runs)}"
                          for k in labels)]
        lines += ["", "| tool | call | first call s | warm s (median, range over rounds) | "
                  "/ ours warm |", "|---|---|---:|---:|---:|"]
        warm = [r["wall_s"] for r in results["runs"]["ours"]]
        ref = statistics.median(warm)
        fresh = results["runs"]["ours fresh process"]
        first = [r["first_call_s"] for r in fresh]
        lines.append(f"| ours | `elastic_constants(atoms)`, fresh calculator | "
                     f"{statistics.median(first):.3f} ({min(first):.3f}-{max(first):.3f}; "
                     f"imports {statistics.median(r['import_s'] for r in fresh):.2f}) | "
                     f"{ref:.4f} ({min(warm):.4f}-{max(warm):.4f}) | 1 |")
        for k in (labels if jax_runs else []):
            w = [r["runs"][k]["wall_s"] for r in jax_runs]
            f = [r["runs"][k]["first_call_s"] for r in jax_runs]
            med = statistics.median(w)
            lines.append(f"| JAX-MD | `jit(athermal_moduli(E_fn, {k}))` | "
                         f"{statistics.median(f):.2f} ({min(f):.2f}-{max(f):.2f}) | "
                         f"{med:.4f} ({min(w):.4f}-{max(w):.4f}) | {med / ref:.1f} |")
        if not jax_runs:
            lines.append("\n(JAX-MD left out: pass --jaxmd-python)")
        return "\n".join(lines)


STUDY = ModuliPeers
