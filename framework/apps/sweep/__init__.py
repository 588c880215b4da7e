"""Campaigns: parameter sweeps of one base case, serially or over MPI ranks.

``gossamer sweep SWEEP.toml --out DIR`` runs every case of a sweep file;
``mpirun -n K gossamer sweep SWEEP.toml --out DIR`` runs the same campaign on
K ranks. A sweep file (paths relative to it)::

    [sweep]
    base = "morley_chamber.toml"    # the case every combination starts from
    mode = "product"                # or "zip": the i-th values of every list together
    figure = "lift"                 # optional: what `gossamer plot DIR` draws
    [sweep.parameters]              # dotted case keys or normalised targets -> values
    "charge.total" = [0.5e-9, 1.0e-9, 2.0e-9]
    "threads.count" = [1, 2]
    "air.viscosity" = { logspace = [-7, -3, 9] }   # 1e-7 ... 1e-3, 9 values
    "F_l_bar" = { linspace = [0.5, 3.5, 7] }      # -> charge.total = F_l_bar W_s / E0
    [sweep.set]                     # fixed overrides of every case
    "time.t_end" = 1.5
    [sweep.derived]                 # expressions of the case after the overrides
    "time.t_end" = "max(1.5, 8 * tau)"

Value forms: a list, or a table with one of ``values``, ``linspace = [a, b,
n]``, ``logspace = [a, b, n]`` (10^a ... 10^b) or ``geomspace = [a, b, n]``.
Normalised targets (paper, Sec. III A) are turned into the physical key of
each combination after its other overrides: ``F_l_bar`` -> ``charge.total``,
``F_v_bar`` -> ``air.viscosity``, ``YI_bar`` -> ``threads.youngs_modulus``.

Each case runs in ``DIR/cases/<case id>/`` (the run directory of ``gossamer
run``: case.toml, summary.json, history.csv, VTK) plus ``record.json`` (status,
reason, wall time, rank). ``DIR/results.csv`` gets one row per case as it
finishes; ``DIR/campaign.log`` lists every start and end; ``DIR/sweep.json``
describes the campaign and its sessions. Running the same command again
resumes: finished (and failed, unless ``--retry-failed``) cases are skipped,
interrupted ones rerun from the start.

MPI: rank 0 owns the table and hands out cases one at a time to whichever rank
asks (dynamic load balancing, most expensive first). Rank 0 computes cases
too and answers the other ranks between the time steps of its own case (a
``gossamer_step_done`` observer), so ``mpirun -n 2`` keeps both cores busy;
``--dedicated-master`` keeps rank 0 free for large rank counts. Every case
builds its PETSc objects on COMM_SELF of the rank running it.
"""


from gossamer.apps.sweep.command import add_command, cmd_sweep
from gossamer.apps.sweep.plan import Plan, Task, load_sweep, parse_where, select
from gossamer.apps.sweep.scheduler import Campaign, list_cases, run_sweep, run_task

__all__ = ["Campaign", "Plan", "Task", "add_command", "cmd_sweep", "list_cases", "load_sweep", "parse_where",
           "run_sweep", "run_task", "select"]
