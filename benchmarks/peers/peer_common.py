"""What the peer scripts share: the configuration file, the model, timing and the JSON answer.

numpy only: imported by ``lammps_peer.py`` and ``jaxmd_peer.py`` in their own
venvs (never by the package, never by the harness).

The configuration file is an ``.npz`` that the harness writes
(``benchmarks/peers/__init__.py``, :func:`write_config` there):

- ``positions`` (N, 2): Cartesian centres in the plane;
- ``radii`` (N,): disc radii (any few distinct values: one species each);
- ``cell`` (3, 3): ASE's rows ``a1 = (L, 0, 0)``, ``a2 = (xy, H, 0)``,
  ``a3 = (0, 0, Lz)``, periodic in x and y;
- ``k``, ``alpha``: the contact law ``E_ij = k / alpha (r_i + r_j - d_ij)^alpha``.

Stress everywhere here: 2x2, energy per area, ASE's sign
(``sigma = (1/A) dE/d eps``, negative under compression; ASE's 3D stress
times ``Lz``).  LAMMPS' pressure tensor and JAX-MD's ``quantity.stress`` are
``-sigma``.
"""
import argparse
import json
import os
import platform
import statistics
import sys
import time
from importlib import metadata

import numpy as np


def load_config(path):
    """The configuration file (module docstring) as a dict of plain arrays and floats."""
    with np.load(path) as d:
        cfg = {"positions": np.array(d["positions"], dtype=float)[:, :2],
               "radii": np.array(d["radii"], dtype=float),
               "cell": np.array(d["cell"], dtype=float),
               "k": float(d["k"]), "alpha": float(d["alpha"])}
    cell = cfg["cell"]
    if cell[0, 1] != 0.0 or np.any(cell[:2, 2] != 0.0) or np.any(cell[2, :2] != 0.0):
        raise ValueError(f"{path}: the cell must be a1 = (L, 0, 0), a2 = (xy, H, 0), "
                         f"a3 = (0, 0, Lz) (LAMMPS' prism); got {cell.tolist()}")
    return cfg


def planar(cell):
    """``(L, xy, H)``: LAMMPS' ``lx``, ``xy``, ``ly`` of the ASE cell rows."""
    return float(cell[0, 0]), float(cell[1, 0]), float(cell[1, 1])


def area(cell):
    return abs(float(cell[0, 0] * cell[1, 1] - cell[0, 1] * cell[1, 0]))


def fractional(positions, cell):
    """Fractional coordinates in [0, 1) (``x = s @ cell[:2, :2]``)."""
    s = np.asarray(positions)[:, :2] @ np.linalg.inv(cell[:2, :2])
    return s - np.floor(s)


def wrapped(positions, cell):
    """The centres wrapped into the cell (forces and stress do not change)."""
    return fractional(positions, cell) @ cell[:2, :2]


def species(radii):
    """``(index, values)``: each disc's species (0, 1, ...) and the distinct radii."""
    values, index = np.unique(radii, return_inverse=True)
    if len(values) > 8:
        raise ValueError(f"{len(values)} distinct radii: the peers take one species per "
                         "radius, a few at most")
    return index, values


def max_force(forces):
    f = np.asarray(forces)[:, :2]
    return float(np.sqrt(np.max(np.sum(f * f, axis=1))))


def medians(fn, target_s=1.0, min_reps=5, max_reps=5000, warmup=2):
    """Seconds per call of ``fn()``: median, 10th and 90th percentiles, calls."""
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while len(times) < max_reps and (len(times) < min_reps
                                     or time.perf_counter() - start < target_s):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    n = len(times)
    return {"median_s": statistics.median(times), "p10_s": times[int(0.1 * (n - 1))],
            "p90_s": times[int(0.9 * (n - 1))], "calls": n}


def versions(names):
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def parser(doc, commands):
    """The command line every peer script takes: ``<command> --config FILE [options]``."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("command", choices=commands)
    p.add_argument("--config", required=True, help="the .npz the harness wrote")
    p.add_argument("--fmax", type=float, default=1e-12, help="max|F_i| to stop at (min, aqs)")
    p.add_argument("--repeats", type=int, default=1, help="runs of each minimisation (min)")
    p.add_argument("--steps", type=int, default=500, help="strain steps (aqs)")
    p.add_argument("--strain-step", type=float, default=1e-4, help="(aqs)")
    p.add_argument("--styles", nargs="+", default=None, help="minimisers (min, aqs)")
    p.add_argument("--target-s", type=float, default=1.0,
                   help="seconds of calls behind each per-call median (percall)")
    return p


def emit(command, tool_versions, body):
    """Print the answer as one JSON document on stdout (what the harness reads)."""
    out = {"command": command, "argv": sys.argv, "versions": tool_versions,
           "python": platform.python_version(), "platform": platform.platform(),
           "load_average_end": list(os.getloadavg())}
    out.update(body)
    json.dump(out, sys.stdout, default=_plain)
    sys.stdout.write("\n")
    sys.stdout.flush()


def _plain(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON: {type(o)}")


def log(*args):
    """Progress on stderr (stdout carries the JSON answer alone)."""
    print(f"[{time.strftime('%H:%M:%S')}]", *args, file=sys.stderr, flush=True)
