"""``gossamer convergence``: the command line of convergence studies."""

from __future__ import annotations

import time as clock
from pathlib import Path

from gossamer.apps.convergence.study import STUDIES, Settings, Study
from gossamer.core.errors import CaseError


def _floats(text: str, option: str) -> list:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CaseError(option, text, "expected comma-separated numbers",
                        "write for example 0.02,0.01,0.005") from None


def _ints(text: str) -> list:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CaseError("--nodes", text, "expected comma-separated integers", "write for example 10,20,40") from None


def cmd_convergence(args) -> int:
    from gossamer.core.case import load_case
    from gossamer.core.vector_width import settle_for_case

    case = load_case(args.case, args.set or [])   # a refused case writes nothing
    settle_for_case(case)  # the base case's width, before the kernels are imported
    studies = STUDIES if args.study in (None, "all") else tuple(s.strip() for s in args.study.split(","))
    settings = Settings()
    if args.dt:
        settings.fixed_dt = _floats(args.dt, "--dt")
    if args.dt_max:
        settings.dt_max = _floats(args.dt_max, "--dt-max")
    if args.nodes:
        settings.nodes = _ints(args.nodes)
    if args.ftol:
        settings.ftol = _floats(args.ftol, "--ftol")
    settings.reference_dt = args.reference_dt
    settings.reference_nodes = args.reference_nodes
    if args.nodes_dt:
        settings.nodes_dt = args.nodes_dt
    settings.shape_time = args.shape_time
    study = Study(case, studies, settings, echo=not args.quiet)
    out = Path(args.out) if args.out else Path("runs") / f"{Path(args.case).stem}_convergence"
    wall0 = clock.perf_counter()
    study.execute()
    meta = study.write(out)
    for name, entry in meta["orders"].items():
        parts = [f"{q.replace('_error', '')} {v['order']:.2f}" for q, v in entry.items() if v["order"] is not None]
        print(f"observed order, {name}: " + (", ".join(parts) or "n/a"))
    failed = [r for r in study.rows if r["status"] != "finished"]
    print(f"{len(study.cache)} runs in {clock.perf_counter() - wall0:.1f} s wall ({len(failed)} failed) -> "
          f"{out / 'convergence.csv'}, {out / 'work_precision.png'}")
    return 0


def add_command(sub) -> None:
    p = sub.add_parser("convergence", help="error against run time over dt, N_t, tolerances, controller, tangent",
                       description="Run a case with one numerical setting changed at a time; write the error "
                                   "of v_z(t_end), z(t) and the thread shape against a closed form or a refined "
                                   "run, with wall and CPU times (convergence.csv), the observed orders "
                                   "(convergence.json) and a work-precision plot (work_precision.png).")
    p.add_argument("case", help="case file (TOML)")
    p.add_argument("--out", help="output directory (default runs/<case name>_convergence)")
    p.add_argument("--study", default="all",
                   help="dt, nodes, tolerance, controller, tangent, a comma-separated list of them, or all")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a case key (repeatable), value in TOML syntax")
    p.add_argument("--dt", help="fixed steps, comma-separated (default 0.04,0.02,0.01,0.005 s)")
    p.add_argument("--dt-max", dest="dt_max", help="dt_max of the adaptive runs (default 0.1,0.03,0.01,0.003 s)")
    p.add_argument("--reference-dt", dest="reference_dt", type=float,
                   help="fixed step of the reference run (default: the finest step / 8)")
    p.add_argument("--nodes", help="N_t of the node study (default 10,20,40,80)")
    p.add_argument("--reference-nodes", dest="reference_nodes", type=int,
                   help="N_t of the node study's reference (default 2 x the largest)")
    p.add_argument("--nodes-dt", dest="nodes_dt", type=float, help="fixed step of the node study (default 0.01 s)")
    p.add_argument("--ftol", help="Newton tolerances (default 1e-3,1e-5,1e-8,1e-11; stol = 1e-4 ftol)")
    p.add_argument("--shape-time", dest="shape_time", type=float,
                   help="time of the shape comparison (default t_end; earlier: interpolated between steps)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_convergence)
