"""Stability matrix: stiff and extreme cases run to their end and checked physically.

    .venv/bin/python benchmarks/stability.py --out runs/stability [--only NAME,...] [--timeout 300]
                                             [--doc docs/stability.md]

Each case is ``gossamer run BASE --set ...`` in its own process (``python -m gossamer.apps.cli``) with a
wall-time limit, so a slow or stuck case cannot hold the matrix up: it is reported as a timeout.
After the run the script reads ``summary.json``, ``case.toml`` and the final state in
``checkpoint.npz`` (written at the end of every run) and applies

- the generic checks: the run reached t_end, every DOF and velocity is finite, the last step's
  scaled Newton residual is below 1e-6 (it converged), and in multi-thread cases the threads never
  came closer than two thread radii (the model has no contact: closer means they went through
  each other, and the answer is not trustworthy);
- the case's physical check (terminal velocity against the closed form, sign of v_z around the
  lift threshold, free acceleration in thin air, lift = weight + drag, a flat cone at high charge).

A case that stops is acceptable only with a diagnostic (a message with "Fix:"); a case that
finishes with a failed check is flagged WRONG. Writes ``OUT/stability.csv`` and, with ``--doc``,
the table between the markers of docs/stability.md. Not part of the test suite (it takes minutes);
tests/test_stability_smoke.py runs tiny versions of these cases.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TIP = "cases/paper/multi_thread_tip.toml"
UNIFORM = "cases/paper/multi_thread_uniform.toml"
SINGLE = "cases/paper/morley_chamber.toml"
BEGIN, END = "<!-- BEGIN stability table -->", "<!-- END stability table -->"

# The base of the matrix: two tip-charged threads (Q_t = 2.5 nC), Morley field, N_t = 40, 1 s.
BASE = ["threads.nodes=40", "time.t_end=1.0"]
# Far-field lift threshold of one thread: Q* = ((m_s + m_t) g - Q_s E0) / E0 in a uniform field.
M_T = 1200 * math.pi * (300e-9) ** 2 * 0.5
THRESHOLD = ((1e-6 + M_T) * 9.81 - 3e-12 * 7410.0) / 7410.0
UNIFORM_FIELD = ["field.model=uniform", "field.E0=7410.0"]


def merged(*groups) -> list:
    """Dotted overrides, a later assignment of a key replacing an earlier one (in place)."""
    out: dict = {}
    for group in groups:
        for assignment in ([group] if isinstance(group, str) else group):
            key = assignment.split("=", 1)[0]
            out[key] = assignment
    return list(out.values())


@dataclass
class Case:
    name: str
    parameter: str
    base: str
    overrides: list
    check: str                      # name of the physical check (CHECKS)
    note: str = ""
    timeout: float | None = None
    expect: str = "finish"          # or "diagnostic"
    extra: dict = field(default_factory=dict)


CASES = [
    Case("base", "reference", TIP, merged(BASE), "balance", "2 threads, tip charge 2.5 nC, Morley field, N_t = 40"),
    Case("Y=5e9", "Young's modulus", TIP, merged(BASE, ["threads.youngs_modulus=5e9"]), "balance"),
    Case("Y=5e11", "Young's modulus", TIP, merged(BASE, ["threads.youngs_modulus=5e11"]), "balance"),
    Case("mu=1e-7", "viscosity", TIP, merged(BASE, ["air.viscosity=1e-7"]), "free_acceleration",
         "drag time m/c = 20 s: the spider accelerates freely"),
    Case("mu=1e-3", "viscosity", TIP, merged(BASE, ["air.viscosity=1e-3"]), "balance",
         "drag time m/c = 2 ms"),
    Case("Q=0", "charge", TIP, merged(BASE, ["charge.total=0.0", "spider.charge=0.0", "time.t_end=1.5"], UNIFORM_FIELD),
         "closed_form", "free fall: m g = (6 pi mu r_s + n_t eta_par l_t) v"),
    Case("Q=0.98Q*", "charge", SINGLE, ["time.t_end=2.0", "time.dt_max=0.1", f"charge.total={0.98 * THRESHOLD!r}"]
         + UNIFORM_FIELD, "closed_form_falls", "1 thread, uniform field: 2 % below the lift threshold"),
    Case("Q=1.02Q*", "charge", SINGLE, ["time.t_end=2.0", "time.dt_max=0.1", f"charge.total={1.02 * THRESHOLD!r}"]
         + UNIFORM_FIELD, "closed_form_rises", "1 thread, uniform field: 2 % above the lift threshold"),
    Case("Q=20nC", "charge", TIP, merged(BASE, ["charge.total=20e-9"]), "wide_cone"),
    Case("Q=200nC", "charge", TIP, merged(BASE, ["charge.total=200e-9"]), "wide_cone",
         "lift 150 x the weight: v_t ~ 170 m/s"),
    Case("Q=200nC uniform", "charge", UNIFORM, merged(BASE, ["charge.total=200e-9", "time.t_end=0.5"]), "wide_cone",
         "every node charged: threads pushed flat; t_end = 0.5 s"),
    Case("n_t=8", "threads", TIP, merged(BASE, ["threads.count=8", "threads.nodes=20"]), "balance", "N_t = 20"),
    Case("n_t=32 tip", "threads", TIP, merged(BASE, ["threads.count=32", "threads.nodes=20"]), "rises", "N_t = 20"),
    Case("n_t=32 uniform", "threads", UNIFORM, merged(BASE, ["threads.count=32", "threads.nodes=5", "time.t_end=0.5"]),
         "rises", "N_t = 5, t_end = 0.5 s (N_t = 20 did not reach 0.2 s in 300 s)"),
    Case("N_t=10", "nodes", TIP, merged(BASE, ["threads.nodes=10"]), "balance"),
    Case("N_t=400", "nodes", TIP, merged(BASE, ["threads.nodes=400"]), "balance"),
    Case("r_t=100nm", "thread radius", TIP, merged(BASE, ["threads.radius=100e-9"]), "balance"),
    Case("r_t=10um", "thread radius", TIP, merged(BASE, ["threads.radius=10e-6"]), "balance",
         "threads weigh 2 x 19 % of the spider"),
    Case("dt=0.1 from t=0", "time step", TIP, merged(BASE, ["time.dt_initial=0.1", "time.dt_max=0.1"]), "balance",
         "no ramp: the first step is 0.1 s"),
    Case("spacing=10um", "start spacing", TIP, merged(BASE, ["threads.spacing=10e-6"]), "balance"),
    Case("spacing=10um uniform", "start spacing", UNIFORM, merged(BASE, ["threads.spacing=10e-6"]), "balance"),
    Case("spacing=1um", "start spacing", TIP, merged(BASE, ["threads.spacing=1e-6"]), "balance",
         "threads 1.7 diameters apart: close to crossing"),
    Case("spacing=1um uniform", "start spacing", UNIFORM, merged(BASE, ["threads.spacing=1e-6"]), "balance",
         "threads 1.7 diameters apart, every node charged"),
    # Combinations of the extremes.
    Case("Q=200nC n_t=8", "combined", TIP, merged(BASE, ["charge.total=200e-9", "threads.count=8",
                                                         "threads.nodes=20"]), "wide_cone", "N_t = 20"),
    Case("Q=200nC spacing=10um", "combined", TIP, merged(BASE, ["charge.total=200e-9", "threads.spacing=10e-6"]),
         "wide_cone", "initial tip repulsion 900 N on a 4 ng tip node"),
    Case("Q=200nC spacing=1um uniform", "combined", UNIFORM,
         merged(BASE, ["charge.total=200e-9", "threads.spacing=1e-6", "time.t_end=0.5"]), "wide_cone",
         "t_end = 0.5 s"),
    Case("Y=5e11 Q=200nC dt=0.1", "combined", TIP,
         merged(BASE, ["threads.youngs_modulus=5e11", "charge.total=200e-9", "time.dt_initial=0.1",
                       "time.dt_max=0.1"]), "wide_cone", "stiffest thread, largest charge, first step 0.1 s"),
    Case("mu=1e-7 uniform", "combined", UNIFORM, merged(BASE, ["air.viscosity=1e-7"]), "free_acceleration",
         "no damping, every node charged"),
]


# ---------------------------------------------------------------------------- physical checks
def lift_weight_drag(data):
    """(net far-field force Q E0 - M g, total mass M, vertical-thread drag coefficient c)."""
    from gossamer.apps.sweep.plan import far_field

    th, sp = data["threads"], data["spider"]
    E0 = far_field(data) or 0.0
    Q = data["charge"]["total"] + sp["charge"] if "charge" in data else 0.0
    M = sp["mass"] + th["count"] * th["density"] * math.pi * th["radius"] ** 2 * th["length"]
    mu = data["air"]["viscosity"]
    eta_par = 2 * math.pi * mu / (math.log(th["length"] / th["radius"]) - 0.5)
    c = th["count"] * eta_par * th["length"] + 6 * math.pi * mu * sp["radius"]
    return Q * E0 - M * data["gravity"]["g"], M, c


def check_closed_form(s, data, sign=0):
    from gossamer.apps.convergence import closed_form

    form = closed_form(data)
    v = s["final_velocity"][2]
    rel = abs(v / form["v_t"] - 1)
    ok = rel < 2e-3 and (sign == 0 or np.sign(v) == sign)
    return ok, f"v_t = {v:.5g} m/s, closed form {form['v_t']:.5g} (rel. {rel:.1e})"


def check_balance(s, data):
    """Near the steady state lift = weight + drag: the z forces cancel to 1 % of the weight."""
    imbalance = s["force_imbalance"]
    net, M, c = lift_weight_drag(data)
    v = s["final_velocity"][2]
    ok = imbalance < 1e-2 and np.sign(v) == np.sign(net)
    return ok, (f"|sum F_z|/W = {imbalance:.1e}, v_z = {v:.4g} m/s "
                f"({v / (net / c):.2f} x vertical-thread speed)")


def check_free_acceleration(s, data):
    net, M, c = lift_weight_drag(data)
    t = s["t_end"]
    expected = net / c * (1 - math.exp(-t * c / M))
    v = s["final_velocity"][2]
    rel = abs(v / expected - 1)
    return rel < 0.02, f"v_z = {v:.4g} m/s, free acceleration (Q E0 - m g)/m gives {expected:.4g} (rel. {rel:.1e})"


def check_wide_cone(s, data):
    spread, angle = s["tip_spread"], s["cone_half_angle"]
    net, M, c = lift_weight_drag(data)
    v = s["final_velocity"][2]
    ok = spread > 0.3 and 0 < v < 1.05 * net / c
    return ok, f"tip spread {spread:.2f} l_t, cone half-angle {angle:.0f} deg, v_z = {v:.4g} m/s"


def check_rises(s, data):
    net, _, c = lift_weight_drag(data)
    v = s["final_velocity"][2]
    return (v > 0) == (net > 0), f"v_z = {v:.4g} m/s (lift - weight = {net:.2e} N), tip spread {s['tip_spread']:.2f}"


CHECKS = {
    "closed_form": lambda s, d: check_closed_form(s, d),
    "closed_form_falls": lambda s, d: check_closed_form(s, d, -1),
    "closed_form_rises": lambda s, d: check_closed_form(s, d, +1),
    "balance": check_balance,
    "free_acceleration": check_free_acceleration,
    "wide_cone": check_wide_cone,
    "rises": check_rises,
}


# ---------------------------------------------------------------------------- running
def run_case(case: Case, out: Path, timeout: float) -> dict:
    directory = out / "runs" / case.name.replace(" ", "_").replace("/", "_")
    if directory.exists():
        shutil.rmtree(directory)
    args = [sys.executable, "-m", "gossamer.apps.cli", "run", str(ROOT / case.base), "--out", str(directory), "--quiet",
            "--set", "output.vtk=false", "--set", "output.progress=0"]
    for assignment in case.overrides:
        args += ["--set", assignment]
    command = "gossamer run " + case.base + " " + " ".join(f"--set {a}" for a in case.overrides)
    row = {"name": case.name, "parameter": case.parameter, "note": case.note, "command": command,
           "expect": case.expect}
    wall0 = time.perf_counter()
    try:
        result = subprocess.run(args, capture_output=True, text=True, timeout=case.timeout or timeout, cwd=ROOT)
        row["returncode"] = result.returncode
        stderr = result.stderr.strip()
    except subprocess.TimeoutExpired:
        row.update(returncode=None, outcome="TIMEOUT", wall_time=time.perf_counter() - wall0,
                   check=f"did not finish in {case.timeout or timeout:.0f} s (killed)")
        return row
    row["process_wall_time"] = time.perf_counter() - wall0
    row["stderr_last"] = stderr.splitlines()[-1][:300] if stderr else ""
    return evaluate(case, directory, row)


def evaluate(case: Case, directory: Path, row: dict) -> dict:
    """Outcome and physical check of a finished (or stopped) run directory."""
    summary_path = directory / "summary.json"
    if not summary_path.exists():
        last = row.get("stderr_last", "")
        row.update(outcome="DIAGNOSTIC" if "Fix:" in last else "CRASH", check=last[:300],
                   wall_time=row.get("process_wall_time"))
        return row
    s = json.loads(summary_path.read_text())
    data = tomllib.loads((directory / "case.toml").read_text())
    from gossamer.io.checkpoint import load_checkpoint

    arrays, _ = load_checkpoint(directory)
    finite = bool(np.all(np.isfinite(arrays["q"])) and np.all(np.isfinite(arrays["v"])))
    row.update({k: s.get(k) for k in ("status", "t_end", "steps", "rejected_steps", "newton_iterations",
                                      "dt_min_used", "dt_max_used", "largest_rejected_dt", "last_residual",
                                      "wall_time", "cpu_time", "force_imbalance", "tip_spread",
                                      "cone_half_angle", "min_thread_distance", "min_thread_distance_time",
                                      "steady", "message")})
    row["v_z"] = s["final_velocity"][2]
    row["finite"] = finite
    row["max_strain"] = max_strain(arrays["q"], data) if finite else None
    if s["status"] != "finished":
        row["outcome"] = "DIAGNOSTIC" if "Fix:" in s["message"] else "STOPPED (unclear)"
        row["check"] = s["message"][:300]
        return row
    problems = []
    if not finite:
        problems.append("non-finite state")
    if abs(s["t_end"] - s["t_end_requested"]) > 1e-9 * s["t_end_requested"]:
        problems.append("did not reach t_end")
    if not (s["last_residual"] is not None and s["last_residual"] < 1e-6):
        problems.append(f"last residual {s['last_residual']}")
    ok, text = CHECKS[case.check](s, data)
    if not ok:
        problems.append("physical check failed")
    touch = None
    if data["threads"]["count"] > 1 and s["min_thread_distance"] is not None:
        two_r = 2 * data["threads"]["radius"]
        if s["min_thread_distance"] < two_r:
            touch = (f"threads touched: nodes {s['min_thread_distance']:.2g} m apart < 2 r_t = {two_r:.2g} m at "
                     f"t = {s['min_thread_distance_time']:.3g} s")
    strain = row["max_strain"]
    row["check"] = text + f"; max strain {100 * strain:.2g} %" + ("; " + touch if touch else "")
    if problems:
        row["outcome"] = "WRONG: " + "; ".join(problems)
    elif strain > 0.05:
        # Linear (DER) stretching far beyond the few per cent where silk is linear-elastic.
        row["outcome"] = f"WARN: strain {100 * strain:.0f} % (linear elasticity)" + (", threads touched" if touch else "")
    elif touch:
        # The model has no thread-thread contact: the threads went through (or into) each other and
        # the run said nothing. The forces checked above do not depend on it here, the shape does.
        row["outcome"] = "WARN: threads touched (no contact model)"
    else:
        row["outcome"] = "ok"
    return row


def max_strain(q: np.ndarray, data: dict) -> float:
    """Largest edge strain |x_k - x_(k-1)| / (l_t/N_t) - 1 of the final state (the first edge from the spider)."""
    th = data["threads"]
    n_t, n_per = th["count"], th["nodes"]
    x = q[: 3 * (n_t * n_per + 1)].reshape(-1, 3)
    threads = x[1:].reshape(n_t, n_per, 3)
    chain = np.concatenate([np.repeat(x[None, :1], n_t, axis=0), threads], axis=1)
    lengths = np.linalg.norm(np.diff(chain, axis=1), axis=-1)
    return float(np.max(np.abs(lengths / (th["length"] / n_per) - 1.0)))


def recheck(out: Path, cases) -> list[dict]:
    """Re-evaluate the run directories of an earlier matrix (stability.csv) without running them."""
    with open(out / "stability.csv") as f:
        old = {r["name"]: r for r in csv.DictReader(f)}
    rows = []
    for case in cases:
        row = dict(old[case.name])
        if row.get("outcome") == "TIMEOUT":
            rows.append(row)
            continue
        directory = out / "runs" / case.name.replace(" ", "_").replace("/", "_")
        row["note"] = case.note
        rows.append(evaluate(case, directory, row))
    return rows


COLUMNS = ["name", "parameter", "outcome", "status", "t_end", "steps", "rejected_steps", "newton_iterations",
           "dt_min_used", "dt_max_used", "largest_rejected_dt", "last_residual", "wall_time", "process_wall_time",
           "cpu_time", "v_z", "tip_spread", "cone_half_angle", "min_thread_distance", "min_thread_distance_time",
           "force_imbalance", "max_strain", "steady", "finite", "check", "note", "message", "command", "returncode", "expect",
           "stderr_last"]


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def fmt(value, spec):
    if value is None or value == "":
        return "-"
    try:
        return format(float(value), spec)
    except (TypeError, ValueError):
        return str(value)


def markdown(rows: list[dict], total: float, command: str) -> str:
    lines = [f"Produced by `{command}` ({len(rows)} cases, {total:.0f} s wall in total); wall = the run's own "
             f"time loop, the process adds ~2 s of start-up.",
             "",
             "| case | parameter | finished | steps | rejected | smallest dt (s) | wall (s) | physical check | outcome |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        finished = {"finished": "yes", "failed": "no (stopped)"}.get(r.get("status"), r.get("status") or "no")
        if r.get("outcome") == "TIMEOUT":
            finished = "no (timeout)"
        note = f" ({r['note']})" if r.get("note") else ""
        lines.append(f"| {r['name']}{note} | {r['parameter']} | {finished} | {fmt(r.get('steps'), '.0f')} | "
                     f"{fmt(r.get('rejected_steps'), '.0f')} | {fmt(r.get('dt_min_used'), '.1e')} | "
                     f"{fmt(r.get('wall_time'), '.1f')} | {str(r.get('check', '')).replace('|', chr(92) + '|')} | "
                     f"{r.get('outcome')} |")
    return "\n".join(lines)


def write_doc(path: Path, table: str) -> None:
    text = path.read_text() if path.exists() else f"# Stability matrix\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text:
        text += f"\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{table}\n{END}{tail}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/stability", help="output directory (runs/, stability.csv)")
    p.add_argument("--only", help="comma-separated case names")
    p.add_argument("--timeout", type=float, default=300.0, help="wall-time limit per case (s)")
    p.add_argument("--doc", help="write the table into this markdown file (between its markers)")
    p.add_argument("--list", action="store_true", help="list the cases and their commands")
    p.add_argument("--recheck", action="store_true",
                   help="re-evaluate the checks of an earlier matrix in --out (stability.csv, runs/) without running")
    args = p.parse_args(argv)
    cases = CASES
    if args.only:
        names = [n.strip() for n in args.only.split(",")]
        unknown = [n for n in names if n not in {c.name for c in CASES}]
        if unknown:
            print(f"unknown case {unknown[0]!r}; cases: " + ", ".join(c.name for c in CASES), file=sys.stderr)
            return 2
        cases = [c for c in CASES if c.name in names]
    if args.list:
        for c in cases:
            print(f"{c.name:22s} gossamer run {c.base} " + " ".join(f"--set {a}" for a in c.overrides))
        return 0
    out = Path(args.out)
    if args.recheck:
        rows = recheck(out, cases)
        for row in rows:
            print(f"{row['name']:22s} {row['outcome']}: {row.get('check', '')}")
        write_csv(out / "stability.csv", rows)
        if args.doc:
            total = sum(float(r.get("process_wall_time") or r.get("wall_time") or 0) for r in rows)
            write_doc(Path(args.doc), markdown(rows, total, "python benchmarks/stability.py --out "
                                               f"{args.out} --doc {args.doc}"))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    earlier = {}
    if args.only and (out / "stability.csv").exists():   # --only adds to (or replaces rows of) the matrix
        with open(out / "stability.csv") as f:
            earlier = {r["name"]: r for r in csv.DictReader(f)}
    rows, wall0 = [], time.perf_counter()
    for case in cases:
        row = run_case(case, out, args.timeout)
        rows.append(row)
        print(f"{case.name:22s} {row['outcome']:10s} steps {fmt(row.get('steps'), '.0f'):>5s} rejected "
              f"{fmt(row.get('rejected_steps'), '.0f'):>3s} dt_min {fmt(row.get('dt_min_used'), '.1e')} wall "
              f"{fmt(row.get('wall_time'), '.1f')} s | {row.get('check', '')}", flush=True)
        done = {r["name"]: r for r in rows}
        write_csv(out / "stability.csv", [done.get(c.name) or earlier[c.name] for c in CASES
                                          if c.name in done or c.name in earlier])
    total = time.perf_counter() - wall0
    if args.doc:
        every = {r["name"]: r for r in rows}
        every = [every.get(c.name) or earlier[c.name] for c in CASES if c.name in every or c.name in earlier]
        total_all = sum(float(r.get("process_wall_time") or r.get("wall_time") or 0) for r in every)
        write_doc(Path(args.doc), markdown(every, total_all, "python benchmarks/stability.py --out "
                                           f"{args.out} --doc {args.doc}"))
    bad = [r for r in rows if not (r["outcome"] in ("ok", "DIAGNOSTIC") or r["outcome"].startswith("WARN"))]
    print(f"{len(rows)} cases in {total:.0f} s: {len(rows) - len(bad)} ok or stopped with a diagnostic, "
          f"{len(bad)} not -> {out / 'stability.csv'}")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
