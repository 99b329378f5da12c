"""The JAX-MD peer (CPU, float64): single point, per-call time and elastic moduli.

The venv (``<venvs>``: any folder outside the repository)::

    python3 -m venv <venvs>/jaxmd
    <venvs>/jaxmd/bin/pip install jax-md

Run it from the repository root (the harness does: ``python -m benchmarks
point_peers|moduli_peers --jaxmd-python <venvs>/jaxmd/bin/python``),
or by hand::

    <venvs>/jaxmd/bin/python benchmarks/peers/jaxmd_peer.py single --config c.npz
    ... percall --config c.npz [--target-s 1]
    ... moduli --config c.npz [--repeats 5]

(``c.npz``: the configuration file of ``peer_common.py``.)  One JSON document
on stdout; progress on stderr.  ``JAX_PLATFORMS=cpu`` and ``jax_enable_x64``
are set here.

The model: ``space.periodic_general(M, fractional_coordinates=True)`` with
``M = cell[:2, :2].T`` (JAX-MD's columns are the lattice vectors), the
centres as fractional coordinates in [0, 1), ``energy.soft_sphere`` by
species (one per distinct radius) with ``sigma_ab = r_a + r_b`` and
``epsilon_ab = k sigma_ab^alpha`` (JAX-MD's ``eps/alpha (1 - r/sigma)^alpha``
is then ``k/alpha (sigma - r)^alpha``), an ``OrderedSparse`` neighbour list
with ``dr_threshold = 0.2`` (the skin).  E, F and sigma come from one
``value_and_grad`` of ``U(R, I + eps)`` in R and eps (``sigma = (1/A)
dU/d eps``, ASE's sign; ``quantity.stress`` is its negative).

- ``single``: E, F (Cartesian, N x 2), sigma.
- ``percall``: seconds per call, the list allocated before: the jitted E+F+S
  on the cached list (``cached_EFS``), and the list's ``update`` (the
  displacement check) then E+F+S in one jitted call (``update_EFS``, the
  step of an MD loop); every call ends with ``block_until_ready``.  The
  first call (trace and compile) is timed on its own.
- ``moduli``: ``jit(elasticity.athermal_moduli(E_fn, check_convergence=True))``
  with its defaults (``cg_tol = 1e-7``, tether 1e-10) and with ``cg_tol =
  1e-12``: the tensor ``C_ijkl = (1/V0) d2U / d eps_ij d eps_kl`` for the
  deformation ``I + eps`` (linear symmetric strain, discs relaxed), the
  first call (trace, compile, run) and ``--repeats`` warm calls timed.
"""
import os
import statistics
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax_md import elasticity, energy, partition, space  # noqa: E402

from peer_common import (area, emit, fractional, load_config, log, medians,  # noqa: E402
                         parser, species, versions)

SKIN = 0.2


def model(cfg):
    """Box, displacement, neighbour-list function and energy (module docstring)."""
    cell = cfg["cell"]
    box = jnp.asarray(cell[:2, :2].T)
    displacement, shift = space.periodic_general(box, fractional_coordinates=True)
    index, radii = species(cfg["radii"])
    sigma = radii[:, None] + radii[None, :]
    neighbours, energy_fn = energy.soft_sphere_neighbor_list(
        displacement, box, species=jnp.asarray(index.astype(np.int32)),
        sigma=jnp.asarray(sigma), epsilon=jnp.asarray(cfg["k"] * sigma ** cfg["alpha"]),
        alpha=cfg["alpha"], dr_threshold=SKIN, fractional_coordinates=True,
        format=partition.OrderedSparse)
    R = jnp.asarray(fractional(cfg["positions"], cell))
    return {"box": box, "R": R, "neighbours": neighbours, "energy": energy_fn,
            "area": area(cell)}


def efs_function(m):
    """``(R, nbrs) -> (E, F, sigma)``: F Cartesian, sigma ASE's sign (module docstring)."""
    I = jnp.eye(2)
    A = m["area"]

    def U(R, eps, nbrs):
        return m["energy"](R, neighbor=nbrs, perturbation=I + eps)

    def efs(R, nbrs):
        E, (gR, gE) = jax.value_and_grad(U, argnums=(0, 1))(R, jnp.zeros((2, 2)), nbrs)
        # periodic_general's transform has an identity derivative in R (a custom
        # JVP), so dU/dR is the Cartesian gradient although R is fractional
        return E, -gR, gE / A
    return efs


def allocate(m):
    nbrs = m["neighbours"].allocate(m["R"])
    if bool(nbrs.did_buffer_overflow):
        raise RuntimeError("JAX-MD neighbour list overflowed at allocation")
    return nbrs


def block(x):
    return jax.tree_util.tree_map(
        lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, x)


def cmd_single(cfg, options):
    m = model(cfg)
    nbrs = allocate(m)
    E, F, S = jax.jit(efs_function(m))(m["R"], nbrs)
    return {"energy": float(E), "forces": np.asarray(F), "stress": np.asarray(S),
            "area": m["area"], "neighbour_capacity": list(nbrs.idx.shape)}


def cmd_percall(cfg, options):
    m = model(cfg)
    nbrs = allocate(m)
    efs = efs_function(m)
    cached = jax.jit(efs)

    @jax.jit
    def update_efs(R, nbrs):
        nbrs = m["neighbours"].update(R, nbrs)
        return efs(R, nbrs), nbrs
    cases, first = {}, {}
    for key, fn in (("cached_EFS", cached), ("update_EFS", update_efs)):
        t0 = time.perf_counter()
        block(fn(m["R"], nbrs))
        first[key] = time.perf_counter() - t0
        cases[key] = medians(lambda: block(fn(m["R"], nbrs)), target_s=options.target_s)
        log(f"{key}: {cases[key]['median_s'] * 1e6:.1f} us (first call {first[key]:.2f} s)")
    return {"cases": cases, "first_call_s": first, "neighbour_capacity": list(nbrs.idx.shape)}


def cmd_moduli(cfg, options):
    m = model(cfg)
    nbrs = allocate(m)
    E, F, S = jax.jit(efs_function(m))(m["R"], nbrs)
    out = {"state": {"energy": float(E), "stress": np.asarray(S),
                     "max_force": float(np.sqrt(np.max(np.sum(np.asarray(F) ** 2, axis=1))))},
           "runs": {}}
    for label, kwargs in (("defaults", {}), ("cg_tol 1e-12", {"cg_tol": 1e-12})):
        fn = jax.jit(elasticity.athermal_moduli(m["energy"], check_convergence=True, **kwargs))
        t0 = time.perf_counter()
        C, converged = block(fn(m["R"], m["box"], neighbor=nbrs))
        first = time.perf_counter() - t0
        walls = []
        for _ in range(max(1, options.repeats)):
            t0 = time.perf_counter()
            C, converged = block(fn(m["R"], m["box"], neighbor=nbrs))
            walls.append(time.perf_counter() - t0)
        out["runs"][label] = {"first_call_s": first, "wall_s": statistics.median(walls),
                              "wall_s_all": walls, "converged": bool(converged),
                              "C": np.asarray(C), "kwargs": kwargs}
        log(f"athermal_moduli {label}: first call {first:.2f} s, warm "
            f"{statistics.median(walls):.3f} s, converged {bool(converged)}")
    return out


COMMANDS = {"single": cmd_single, "percall": cmd_percall, "moduli": cmd_moduli}


def main():
    options = parser(__doc__, list(COMMANDS)).parse_args()
    cfg = load_config(options.config)
    body = COMMANDS[options.command](cfg, options)
    body.update(n=len(cfg["radii"]), k=cfg["k"], alpha=cfg["alpha"], skin=SKIN,
                devices=[str(d) for d in jax.devices()], x64=bool(jax.config.jax_enable_x64))
    emit(options.command, versions(("jax-md", "jax", "jaxlib", "numpy")), body)


if __name__ == "__main__":
    main()
