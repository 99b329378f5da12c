"""One E+F+S call beside LAMMPS and JAX-MD: agreement and time per call, in one sitting.

    python -m benchmarks point_peers --lammps-python <venvs>/lammps/bin/python \\
        --jaxmd-python <venvs>/jaxmd/bin/python
    python -m benchmarks point_peers --alphas 2 --rounds 1       # quicker, no peers
    python -m benchmarks point_peers --smoke       # N = 64, one round, no peers

The peers' system (``systems.packing``: ``random_packing(N, 0.90,
tilt=0.1, seed=12345)``, radii 0.5 and 0.7, k = 1) at ``--alphas`` (2 and 2.5),
N = ``--n`` (1024), written once to a configuration file that every tool
reads (``benchmarks/peers/__init__.py``).

Agreement (once, the figures do not vary): E, F and the 2D stress of the
package (``get_potential_energy``, ``get_forces``, ``get_stress`` times
``Lz``), of each peer (``single``: LAMMPS ``run 0``, harmonic/cut at alpha =
2, lepton otherwise; JAX-MD's ``value_and_grad``) and of the O(N^2)
brute force of ``tests/reference.py``: relative E, max |dF| (absolute and
over max |F|), max |dS| over max |S|.

Time per call, medians, in ``--rounds`` rounds, the order of ours, LAMMPS
and JAX-MD rotated from round to round:

- ours: ``kernel E+F+S`` (``kernels.energy_forces_stress`` on the
  calculator's pair view: no state check, no list update) and ``ASE F+S``
  (``get_forces()`` + ``get_stress()`` through ASE after an untimed move of
  ~1e-4 mean diameters, the list cached), timed interleaved (``timing.py``);
- LAMMPS (``lammps_peer.py percall``): its own C++ loop (``run n``, E and the
  pressure tensor at every step, positions fixed, the list never rebuilt)
  and ``run 0`` from Python (setup and a list build every call);
- JAX-MD (``jaxmd_peer.py percall``): jitted E+F+S on the cached list, and
  ``update`` (the displacement check) + E+F+S in one jitted call; the first
  call (trace and compile) apart.

Printed: per alpha, the agreement table and the time table (median over the
rounds' medians, the range over rounds, ratio to ours through ASE).
Nothing asserts on a time.
"""
import statistics
import tempfile
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, kernels

from ..percall import ASE_CALLS, ase_case
from ..study import Study
from ..systems import K, brute_force, packing, positions_frames, warm_up
from ..timing import Case, interleaved
from . import agreement, planar_stress, rotated, run_peer, write_config

PEERS = {"LAMMPS": "lammps", "JAX-MD": "jaxmd"}
#: the rows of the time table: (tool, case key, label)
ROWS = [("ours", "kernel_EFS", "kernel E+F+S (pair view, no checks)"),
        ("ours", "ase_EFS", "ASE get_forces + get_stress after a move (cached list)"),
        ("LAMMPS", "loop_EFS", "its C++ loop, `run n`, E+F+S each step (list cached)"),
        ("LAMMPS", "run0_EFS", "`run 0` from Python (setup + list build each call)"),
        ("JAX-MD", "cached_EFS", "jit E+F+S, cached list"),
        ("JAX-MD", "update_EFS", "jit list update (check) + E+F+S")]


def system(n, alpha):
    atoms = packing(n)
    atoms.calc = GranularCalculator(k=K, alpha=alpha)
    return atoms


def ours_values(atoms):
    return {"energy": atoms.get_potential_energy(), "forces": atoms.get_forces()[:, :2],
            "stress": planar_stress(atoms)}


def reference_values(atoms):
    p = atoms.calc.parameters
    ref = brute_force()(atoms.positions, atoms.cell.array, atoms.arrays["radius"],
                        k=p["k"], alpha=p["alpha"])
    s = ref["stress"] * atoms.cell.array[2, 2]
    return {"energy": ref["energy"], "forces": ref["forces"][:, :2],
            "stress": np.array([[s[0], s[5]], [s[5], s[1]]])}


def ours_cases(n, alpha):
    """Ours through ASE and the bare kernel, each on its own Atoms and calculator."""
    base = system(n, alpha)
    frames = positions_frames(base)
    via_ase = system(n, alpha)
    kernel_atoms = system(n, alpha)
    view = kernel_atoms.calc.pair_view(kernel_atoms)
    volume = abs(np.linalg.det(kernel_atoms.cell.array))
    return [Case("kernel_EFS", lambda: kernels.energy_forces_stress(view, volume)),
            ase_case("ase_EFS", via_ase, ASE_CALLS["EFS"], frames)]


class PointPeers(Study):
    """The agreement and the rounds of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--lammps-python", help="python of a venv with lammps[mpi]")
        parser.add_argument("--jaxmd-python", help="python of a venv with jax-md")
        parser.add_argument("--n", type=int, default=1024)
        parser.add_argument("--alphas", type=float, nargs="+", default=[2.0, 2.5])
        parser.add_argument("--rounds", type=int, default=2)
        parser.add_argument("--target-s", type=float, default=1.0,
                            help="seconds of calls behind each case's median in a round")

    @classmethod
    def smoke(cls, options):
        """N = 64, one round, short batches; the peers left out."""
        options.n, options.rounds, options.target_s = 64, 1, 0.05
        options.lammps_python = options.jaxmd_python = None

    def setup(self):
        o = self.options
        self.peers = {name: python for name, python in
                      (("LAMMPS", o.lammps_python), ("JAX-MD", o.jaxmd_python)) if python}
        self.folder = tempfile.TemporaryDirectory()
        self.configs = {alpha: write_config(Path(self.folder.name) / f"alpha{alpha}.npz",
                                            system(o.n, alpha), by="point_peers", alpha=alpha)
                        for alpha in o.alphas}
        warm_up()
        for alpha in o.alphas:                  # compiled paths of this alpha, untimed
            interleaved(ours_cases(64, alpha), 1, 0.01)

    def run(self):
        o = self.options
        out = {"n": o.n, "alphas": o.alphas, "rounds": o.rounds, "peers": list(self.peers),
               "agreement": {}, "times": {}, "peer_runs": {}}
        for alpha in o.alphas:
            atoms = system(o.n, alpha)
            values = {"ours": ours_values(atoms), "brute force": reference_values(atoms)}
            for name, python in self.peers.items():
                answer = run_peer(python, PEERS[name], "single", self.configs[alpha])
                values[name] = answer
                out["peer_runs"][f"{name} single alpha={alpha}"] = {
                    k: answer.get(k) for k in ("versions", "style", "load_average_end")}
            out["agreement"][str(alpha)] = {
                f"{b} vs {a}": agreement(values[a], values[b])
                for a, b in [("brute force", "ours")] +
                [(ref, name) for name in self.peers for ref in ("ours", "brute force")]}
            self.log(f"alpha = {alpha}: agreement done")
        tools = ["ours"] + list(self.peers)
        times = {(alpha, tool, key): [] for alpha in o.alphas for tool, key, _ in ROWS}
        first_calls = {alpha: [] for alpha in o.alphas}
        for r in range(o.rounds):
            for tool in rotated(tools, r):
                for alpha in o.alphas:
                    if tool == "ours":
                        cases = ours_cases(o.n, alpha)
                        result = interleaved(cases, 5, o.target_s / 5)
                    else:
                        answer = run_peer(self.peers[tool], PEERS[tool], "percall",
                                          self.configs[alpha], "--target-s", o.target_s)
                        result = answer["cases"]
                        if tool == "JAX-MD":
                            first_calls[alpha].append(answer["first_call_s"])
                        out["peer_runs"][f"{tool} percall alpha={alpha} round {r + 1}"] = {
                            k: answer.get(k) for k in ("versions", "style", "load_average_end",
                                                       "steps_per_repeat")}
                    for key, summary in result.items():
                        times[(alpha, tool, key)].append(summary)
                self.log(f"round {r + 1}: {tool} done")
        out["times"] = {str(alpha): {f"{tool} {key}": times[(alpha, tool, key)]
                                     for tool, key, _ in ROWS if times[(alpha, tool, key)]}
                        for alpha in o.alphas}
        out["jaxmd_first_call_s"] = {str(a): v for a, v in first_calls.items()}
        self.folder.cleanup()
        return out

    def report(self, results):
        lines = [f"One E+F+S call, N = {results['n']}, phi = 0.90, tilt 0.1, k = 1; "
                 f"{results['rounds']} rounds"]
        for alpha in results["alphas"]:
            a = str(alpha)
            lines += ["", f"alpha = {alpha:g}: agreement", "",
                      "| b vs a | rel. E | max abs dF | max abs dF / max abs F | "
                      "max abs dS / max abs S |", "|---|---:|---:|---:|---:|"]
            for pair, d in results["agreement"][a].items():
                lines.append(f"| {pair} | {d['energy_rel']:.1e} | {d['forces_max_abs']:.1e} | "
                             f"{d['forces_rel']:.1e} | {d['stress_rel']:.1e} |")
            rows = results["times"][a]
            ref = statistics.median(x["median_s"] for x in rows["ours ase_EFS"])
            lines += ["", f"alpha = {alpha:g}: time per call (median over the rounds' medians, "
                      "range over rounds)", "",
                      "| tool | call | µs | range | / ours via ASE |", "|---|---|---:|---|---:|"]
            for tool, key, label in ROWS:
                runs = rows.get(f"{tool} {key}")
                if not runs:
                    continue
                med = [x["median_s"] * 1e6 for x in runs]
                m = statistics.median(med)
                lines.append(f"| {tool} | {label} | {m:.1f} | {min(med):.1f}-{max(med):.1f} | "
                             f"{m / (ref * 1e6):.2f} |")
            first = results["jaxmd_first_call_s"].get(a)
            if first:
                lines.append("\nJAX-MD first calls (trace + compile), s: " + "; ".join(
                    f"{k} {min(f[k] for f in first):.2f}-{max(f[k] for f in first):.2f}"
                    for k in first[0]))
        missing = [name for name in PEERS if name not in results["peers"]]
        if missing:
            lines.append(f"\n({', '.join(missing)} left out: pass --lammps-python / "
                         "--jaxmd-python)")
        return "\n".join(lines)


STUDY = PointPeers
