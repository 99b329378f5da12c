"""Could a choice of method per AQS step reach the target?  FIRE and Newton, step by step.

    python -m benchmarks aqs_oracle                 # N = 1024, 100 steps, 2 rounds
    python -m benchmarks aqs_oracle --steps 50 --rounds 1
    python -m benchmarks aqs_oracle --smoke         # N = 64, 3 steps, 1 round

The packing of ``aqs_peers`` (``systems.jammed``: N discs at p = 1e-3),
sheared in ``--steps`` steps of 1e-4 by ``quasistatic_shear`` to
``max|F_i| < 1e-12``, once with the package FIRE (the default) and once with
``optimizer=Newton``: each method its own chain, as ``aqs_peers`` runs them.
Each step's wall time is the time between two calls of the ``callback`` of
``quasistatic_shear`` (the relaxation and the step's record, alike for both);
Newton's record says whether the step fell back to FIRE (``newton+fire``).
Per round (the order of the two chains alternates from round to round):

- the Newton steps that did not fall back ("clean") and those that did, and
  on each kind the median step time of Newton and of FIRE at the same step;
- the oracle: the time if every step took the faster of the two methods,
  as a speed-up over the FIRE chain (``sum t_FIRE / sum min(t_FIRE,
  t_Newton)``); and the clean steps' own speed-up (``sum t_FIRE / sum
  t_Newton`` over them).

The oracle is an upper bound on any rule choosing the method per step, and it
is optimistic: after the two chains land in different minima (at a plastic
event) a step of one is not the same step of the other.  Nothing asserts on a
time.
"""
import statistics
import time

from ase_granular import GranularCalculator, quasistatic_shear
from ase_granular.optimize import Newton

from .study import Study
from .systems import FMAX, jammed

STRAIN_STEP = 1e-4
METHODS = ("FIRE", "Newton")


def chain(base, steps, method):
    """Per-step wall seconds and methods of one AQS chain of ``steps`` steps."""
    atoms = base.copy()
    atoms.calc = GranularCalculator()
    kw = {"optimizer": Newton} if method == "Newton" else {}
    times, methods = [], []
    last = [time.perf_counter()]

    def tick(record, _atoms):
        now = time.perf_counter()
        times.append(now - last[0])
        methods.append(record["method"])
        last[0] = now

    quasistatic_shear(atoms, steps * STRAIN_STEP, STRAIN_STEP, fmax=FMAX, progress=False,
                      callback=tick, **kw)
    return {"seconds": times, "methods": methods}


def summary(fire, newton):
    """The figures of one round (module docstring) from its two chains."""
    t_f, t_n = fire["seconds"], newton["seconds"]
    clean = [i for i, m in enumerate(newton["methods"]) if m == "newton"]
    fell = [i for i, m in enumerate(newton["methods"]) if m != "newton"]

    def median_ms(t, steps):
        return 1e3 * statistics.median(t[i] for i in steps) if steps else None
    oracle = sum(t_f) / sum(min(a, b) for a, b in zip(t_f, t_n))
    return {"relaxations": len(t_f), "clean": len(clean), "fell_back": len(fell),
            "fire_s": sum(t_f), "newton_s": sum(t_n),
            "clean_newton_ms": median_ms(t_n, clean),
            "clean_fire_ms": median_ms(t_f, clean),
            "fell_newton_ms": median_ms(t_n, fell),
            "fell_fire_ms": median_ms(t_f, fell),
            "newton_faster": sum(b < a for a, b in zip(t_f, t_n)),
            "oracle_speedup": oracle,
            "clean_speedup": (sum(t_f[i] for i in clean) / sum(t_n[i] for i in clean)
                              if clean else None)}


class AqsOracle(Study):
    """The rounds of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--steps", type=int, default=100, help="strain steps of 1e-4")
        parser.add_argument("--rounds", type=int, default=2)
        parser.add_argument("--n", type=int, default=1024, help="discs")

    @classmethod
    def smoke(cls, options):
        """N = 64, 3 steps, one round."""
        options.n, options.steps, options.rounds = 64, 3, 1

    def setup(self):
        self.base = jammed(self.options.n)
        for method in METHODS:
            chain(self.base, 2, method)                       # compile, untimed

    def run(self):
        o = self.options
        rounds = []
        for r in range(o.rounds):
            chains = {}
            for method in (METHODS if r % 2 == 0 else METHODS[::-1]):
                chains[method] = chain(self.base, o.steps, method)
                self.log(f"round {r + 1}: {method} done")
            rounds.append({"chains": chains,
                           "summary": summary(chains["FIRE"], chains["Newton"])})
        return {"n": o.n, "steps": o.steps, "rounds": rounds}

    def report(self, results):
        def ms(x):
            return "-" if x is None else f"{x:.1f}"
        lines = [f"AQS, N = {results['n']}, p = 1e-3, {results['steps']} steps of "
                 f"{STRAIN_STEP:g} to max|F| < {FMAX:g}, each method its own chain", "",
                 "| round | relaxations | Newton clean / fell back | clean: Newton / FIRE ms "
                 "(medians) | fell back: Newton / FIRE ms | Newton faster | FIRE s / Newton s "
                 "| oracle / FIRE | clean steps: FIRE / Newton |",
                 "|---:|---:|---|---|---|---:|---|---:|---:|"]
        for r, one in enumerate(results["rounds"], 1):
            s = one["summary"]
            clean = "-" if s["clean_speedup"] is None else f"{s['clean_speedup']:.2f}"
            lines.append(f"| {r} | {s['relaxations']} | {s['clean']} / {s['fell_back']} | "
                         f"{ms(s['clean_newton_ms'])} / {ms(s['clean_fire_ms'])} | "
                         f"{ms(s['fell_newton_ms'])} / {ms(s['fell_fire_ms'])} | "
                         f"{s['newton_faster']} | {s['fire_s']:.2f} / {s['newton_s']:.2f} | "
                         f"{s['oracle_speedup']:.2f} | {clean} |")
        return "\n".join(lines)


STUDY = AqsOracle
