"""A mutation run over the force terms' Jacobian code and the assembler: do the tests catch known faults?

    .venv/bin/python -m benchmarks.mutation            # every mutant; prints the table of docs/validation.md
    .venv/bin/python -m benchmarks.mutation --list     # the mutants, nothing run

Each mutant is one textual fault (a sign flipped in a Jacobian entry, a dropped term, an off-by-one
stencil, a factor 2 in a force) applied to a copy of the project in a temporary directory; the tests
that cover the code (``TESTS``) then run against the copy (its framework/ and plugins/ first on the
path, the compiled kernels' cache of its own). A mutant is killed when a test fails. Not part of
``make test``: each mutant recompiles its kernels (about 10 s) and runs the tests (about 20 s).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ["tests/test_contract.py", "tests/test_checker.py", "tests/test_compiled_kernels.py", "tests/test_forces.py",
         "tests/test_assembler.py", "tests/test_elastic.py", "tests/test_validation.py"]


@dataclass(frozen=True)
class Mutant:
    path: str
    old: str
    new: str
    what: str


MUTANTS = [
    Mutant("plugins/rod/kernels.py", "                    J[i, r, 3 + s] = h\n", "                    J[i, r, 3 + s] = -h\n",
           "stretching: the sign of the off-diagonal Jacobian block"),
    Mutant("plugins/rod/kernels.py", "            c = EA * strain / length\n", "            c = 0.0\n",
           "stretching: the geometric stiffness (EA strain / length, across the edge) dropped"),
    Mutant("plugins/rod/kernels.py", "            F[i, 3 + j] = -g * t[j]\n", "            F[i, 3 + j] = -2.0 * g * t[j]\n",
           "stretching: a factor 2 in the force on the edge's head"),
    Mutant("plugins/rft/kernels.py", "                J[k, r0 + i, r0 + j] = -a * ((eta_perp if i == j else 0.0) + d_eta * t[i] * t[j])\n",
           "                J[k, r0 + i, r0 + j] = -a * ((eta_perp if i == j else 0.0) - d_eta * t[i] * t[j])\n",
           "RFT: the sign of the anisotropic part of the velocity Jacobian"),
    Mutant("plugins/rft/kernels.py", "        if not tangent_jacobian:\n            continue\n",
           "        if True:\n            continue\n", "RFT: the tangent's derivative dropped"),
    Mutant("plugins/coulomb/near.py", "            c5 = 3.0 * c3 / d2\n", "            c5 = 2.0 * c3 / d2\n",
           "Coulomb pairs: 2 for 3 in the r r^T/|r|^5 term of the Jacobian"),
    Mutant("plugins/coulomb/near.py", "                    J[p, u, 3 + v] = -K\n", "                    J[p, u, 3 + v] = K\n",
           "Coulomb pairs: the sign of the cross block"),
    Mutant("plugins/stokes_drag.py", "        J = self._minus_eye * (self.coefficient / step.dt) if jacobian else None\n",
           "        J = self._minus_eye * (self.coefficient / step.dt / 2) if jacobian else None\n",
           "Stokes drag: a factor 1/2 in the Jacobian"),
    Mutant("plugins/electrostatic_lift.py", "        J = (self.charge * dEdz)[:, None, None] if jacobian else None\n",
           "        J = (0.0 * self.charge * dEdz)[:, None, None] if jacobian else None\n",
           "lift: dE/dz dropped from the Jacobian"),
    Mutant("framework/solve/assembler.py", "                    cols.append(np.tile(stencils, (1, w)).ravel())\n",
           "                    cols.append(np.tile(np.roll(stencils, 1, axis=1), (1, w)).ravel())\n",
           "assembler: the Jacobian's columns off by one within each stencil"),
    Mutant("framework/solve/assembler.py", "        self.value_scale[: self.free.size] *= -1.0\n", "",
           "assembler: the inertia's sign in the Jacobian"),
]


def run_mutant(mutant: Mutant, python: str) -> tuple[bool, str, float]:
    """(killed, the first failing test or '', wall s) of one mutant."""
    with tempfile.TemporaryDirectory(prefix="gossamer-mutant-") as tmp:
        copy = Path(tmp) / "project"
        shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".venv", ".git", "runs", "__pycache__", "_build"))
        target = copy / mutant.path
        text = target.read_text()
        if text.count(mutant.old) != 1:
            raise SystemExit(f"mutant '{mutant.what}': its line is not in {mutant.path} exactly once")
        target.write_text(text.replace(mutant.old, mutant.new))
        # Import the copy's packages as gossamer and gossamer_plugins, with a numba cache of their own.
        (copy / "gossamer").symlink_to(copy / "framework")
        (copy / "gossamer_plugins").symlink_to(copy / "plugins")
        env = {**os.environ, "PYTHONPATH": str(copy), "NUMBA_CACHE_DIR": str(Path(tmp) / "numba"),
               "GOSSAMER_THREADS": "1"}
        started = time.perf_counter()
        done = subprocess.run([python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *TESTS], cwd=copy,
                              env=env, capture_output=True, text=True)
        failed = next((line.split(" ", 1)[1] for line in done.stdout.splitlines() if line.startswith("FAILED ")), "")
        return done.returncode != 0, failed.split(" - ")[0], time.perf_counter() - started


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--list", action="store_true", help="list the mutants and run nothing")
    args = parser.parse_args(argv)
    if args.list:
        for k, mutant in enumerate(MUTANTS, 1):
            print(f"{k:2d} {mutant.path}: {mutant.what}")
        return 0
    rows, killed = [], 0
    for mutant in MUTANTS:
        dead, test, wall = run_mutant(mutant, sys.executable)
        killed += dead
        rows.append(f"| {mutant.what} | `{mutant.path}` | {'killed by `' + test + '`' if dead else 'SURVIVED'} |")
        print(rows[-1], f"({wall:.0f} s)", file=sys.stderr, flush=True)
    print(f"{killed} of {len(MUTANTS)} mutants killed\n")
    print("| mutant | file | |\n| --- | --- | --- |")
    print("\n".join(rows))
    return 0 if killed == len(MUTANTS) else 1


if __name__ == "__main__":
    sys.exit(main())
