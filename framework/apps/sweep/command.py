"""``gossamer sweep``: the command line of campaigns."""

from __future__ import annotations

from gossamer.apps.sweep.scheduler import list_cases, run_sweep
from gossamer.core.errors import CaseError



def cmd_sweep(args) -> int:
    if args.list:
        for row in list_cases(args.sweep, args.out, args.set or [], args.where or []):
            label = ", ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                              for k, v in row["params"].items())
            print(f"{row['index'] + 1:4d} {row['case_id']} {row['state']:11s} {label}")
        return 0
    if not args.out:
        raise CaseError("--out", "", "a sweep needs a campaign directory", "add --out DIR")
    stats = run_sweep(args.sweep, args.out, args.set or [], args.where or [], args.retry_failed,
                      args.dedicated_master, echo=not args.quiet, stop_after=args.stop_after)
    if stats.get("worker"):
        return 2 if stats.get("refused") else 0
    if stats["left"]:
        return 3
    return 0 if stats["failed"] == 0 else 1


def add_command(sub) -> None:
    p = sub.add_parser("sweep", help="run a campaign of cases (serially, or over MPI ranks with mpirun)",
                       description="Run every case of a sweep file; under mpirun the cases are spread "
                                   "over the ranks. Running it again resumes the campaign.")
    p.add_argument("sweep", help="sweep file (TOML with a [sweep] table)")
    p.add_argument("--out", help="campaign directory (results.csv, cases/<id>/, campaign.log)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a case key of every case (repeatable; beats [sweep.set] and [sweep.derived], "
                        "not [sweep.parameters])")
    p.add_argument("--where", action="append", metavar="KEY=V1[,V2...]",
                   help="run only the cases whose parameter KEY has one of these values (repeatable)")
    p.add_argument("--retry-failed", action="store_true", help="run failed cases again instead of skipping them")
    p.add_argument("--dedicated-master", action="store_true",
                   help="under mpirun, rank 0 only coordinates (for many ranks) instead of computing too")
    p.add_argument("--stop-after", type=float, metavar="SECONDS",
                   help="start no new case after this wall time (end before a job's time limit; exit status 3 "
                        "while cases are left)")
    p.add_argument("--list", action="store_true", help="list the cases and their state; run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_sweep)
