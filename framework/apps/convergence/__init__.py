"""Error against run time: convergence studies of one case over its numerical settings.

``gossamer convergence CASE.toml --out DIR [--study dt|nodes|tolerance|controller|tangent|all]``
runs the case with one numerical setting changed at a time and measures, for
each run, the error of the outputs that matter against a reference, together
with the run's wall and CPU time:

- ``vt_error``: the spider's v_z at t_end (the terminal velocity once the run
  is steady) against the closed form where one exists (one vertical thread, or
  uncharged threads, in a uniform field: lift = weight + drag), otherwise
  against the reference run. A steady state carries no time-step error (it is a
  fixed point of backward Euler for every dt): what dt changes is how far the
  transient exp(-t/tau) has decayed by t_end, so against a closed form this
  error has a floor, the physical residue of the transient;
- ``z_error``: max over the run's own step times of |z(t_k) - z_ref(t_k)|, the
  spider trajectory against the reference run (interpolated linearly on its
  much finer grid);
- ``shape_error``: the thread shape at ``shape_time`` (default t_end) relative
  to the spider, compared at the material points s/l_t = 0, 0.1, ..., 1 of
  every thread (linear interpolation along the thread), max over threads and
  points (m).

Studies (each a set of runs; a setting shared by two studies runs once):

- ``dt``: fixed steps (``dt_initial = dt_max = dt``) and the adaptive paper
  controller at several ``dt_max``. The reference is a fixed-step run at
  ``reference_dt`` (default: the finest dt / 8) with the case's N_t;
- ``nodes``: N_t at a fixed dt (``nodes_dt``), against a run with
  ``reference_nodes`` (default 2 x the largest) at the same dt;
- ``tolerance``: Newton tolerances ``solver.ftol`` = f with ``solver.stol`` =
  1e-4 f (the default pair is 1e-8, 1e-12), at the case's own time settings;
- ``controller``: the ``newton`` step controller against the ``paper`` one, at
  each ``dt_max``;
- ``tangent``: lagged RFT tangents (``[plugins.rft_drag] lagged_tangent``)
  against the exact ones, at each ``dt_max``.

Outputs: ``DIR/convergence.csv`` (one row per run), ``DIR/convergence.json``
(the settings, the references and the observed orders: the least-squares slope
of log error against log dt over the fixed-step runs, and against log N_t,
negated, over the node study) and ``DIR/work_precision.png`` (error against
CPU time, log-log, one panel per output; the wall and CPU time of every run
are in the CSV). Nothing is written if the case is refused. Runs write no run
directories.
"""

from gossamer.apps.convergence.command import add_command, cmd_convergence
from gossamer.apps.convergence.report import COLUMNS, markdown_table, plot_work_precision, read_csv, write_csv
from gossamer.apps.convergence.study import (STUDIES, RunResult, Settings, Study, closed_form, errors_against,
                                             material_points, observed_order, pairwise_orders, relative_shape,
                                             rigid_trajectory, run_variant)

__all__ = ["COLUMNS", "STUDIES", "RunResult", "Settings", "Study", "add_command", "closed_form", "cmd_convergence",
           "errors_against", "markdown_table", "material_points", "observed_order", "pairwise_orders",
           "plot_work_precision", "read_csv", "relative_shape", "rigid_trajectory", "run_variant", "write_csv"]
