"""Where a scene's steps get hard: its crowding layer by layer, and GMRES on a step's Newton systems.

    .venv/bin/python benchmarks/hard_steps.py march S100u 4e-4 s100u.npz [--set KEY=VALUE ...]
    .venv/bin/python benchmarks/hard_steps.py layers S100u s100u.npz
    .venv/bin/python benchmarks/hard_steps.py step S100u s100u.npz 1e-4 [--spider-layers 1,2,4] [--full] [--ring]
    .venv/bin/python benchmarks/hard_steps.py resume S100u s100u.npz 90 [--verbose] [--save FILE] [--set ...]
    .venv/bin/python benchmarks/hard_steps.py eliminate S100u s100u.npz 6e-5 [--crowd-layers 6] [--crowd-pairs]
    .venv/bin/python benchmarks/hard_steps.py eliminate-march S100u s100u.npz 1500 --damped [--crowd-layers 0]

``march`` advances a benchmark scene to a time and saves (t, q, v); ``resume``
marches on from a saved state for a wall budget (s), with its own settings,
starting at the rule's dt_initial (``--set time.dt_initial=...``); each
step's line (``march``, ``resume --verbose``) names the tries it rejected,
with their reason and last residual. ``layers``
prints, for each position along the threads, the closest node of another
thread and the repulsion's stiffness sum_k k_e q_i q_k / r_ik^3 (N/m) over the
other threads' nodes: where it exceeds mass/dt^2 + drag/dt, the lean
preconditioner, which holds no coupling between threads, misses the step's
dominant term.
``step`` takes one backward-Euler step of ``dt`` from the saved state and, for
each Newton iteration, solves the Newton system with scipy's GMRES (the
solver's rtol and restart) on several preconditioners: the lean LU, the lean
LU plus every pair between threads among the first K layers (the spider's
crowded neighbourhood), with ``--full`` the solver's full LU and with
``--same-layer`` the lean LU plus every pair between threads at the same
height, and with ``--ring`` the ring preconditioner (``gossamer.solve.ring``). It prints the fastest node's move in dt, each Newton iteration's
largest residual entries, the iterations and the true relative residual
each preconditioner needed, and, with ``--modes``, the largest eigenvalues of J P^-1 - 1 (Arnoldi). The Newton
update taken is the lean one's. ``eliminate`` takes such a step by Newton
with nonlinear elimination of the spider's crowd (``eliminate_step``), and
``eliminate-march`` marches by such steps (``march_eliminating``).
Diagnostics only: nothing here is on the solver's path.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as sla  # noqa: E402

CHUNK = 512  # rows of the crowding table computed at once (CHUNK x n distances)


def build(scene_name: str, extra: list[str]):
    """A Simulation of a benchmark scene with ``--set`` overrides (no output directory)."""
    from benchmarks.__main__ import scene_simulation

    return scene_simulation(scene_name, extra)


def advance(sim, t_stop: float, budget: float = np.inf, echo=print) -> dict:
    """Step the integrator to ``t_stop`` or past ``budget`` wall seconds; what was done, and the t reached."""
    integ = sim.integrator
    done = {"t_start": integ.t, "steps": 0, "rejected": 0, "newton": 0, "gmres": 0}
    t0 = time.perf_counter()
    while integ.t < t_stop * (1.0 - 1e-12) and time.perf_counter() - t0 < budget:
        record, rejected = integ.advance(t_stop - integ.t)
        done["steps"] += 1
        done["rejected"] += len(rejected)
        done["newton"] += record.iterations + sum(r.iterations for r in rejected)
        done["gmres"] += record.linear_iterations + sum(r.linear_iterations for r in rejected)
        speed = np.linalg.norm(integ.v[: 3 * sim.scene.n_nodes].reshape(-1, 3), axis=1).max()
        tries = "".join(f" [rejected dt={r.dt:.3g} s: {r.reason} after {r.iterations} Newton iterations, "
                        f"residual {r.residual:.2g}]" for r in rejected)
        echo(f"t={integ.t:.4g} s dt={record.dt:.3g} s newton={record.iterations} "
             f"gmres={record.linear_iterations} rejected={len(rejected)} fastest node {speed:.3g} m/s "
             f"wall={time.perf_counter() - t0:.1f} s" + tries)
    done.update(t=integ.t, wall_s=time.perf_counter() - t0)
    return done


def state_of(integ) -> dict:
    """(t, q, v) of an integrator, as saved by ``march`` and ``resume --save``."""
    return {"t": np.array(integ.t), "q": integ.q.copy(), "v": integ.v.copy()}


def march(sim, t_stop: float, echo=print) -> dict:
    """Advance the simulation's integrator from rest to ``t_stop``; (t, q, v) as a dict of arrays."""
    advance(sim, t_stop, echo=echo)
    return state_of(sim.integrator)


def resume(sim, state: dict, budget: float, echo=print) -> dict:
    """March on from ``state`` for ``budget`` wall seconds; steps, rejections and iterations done, and t reached."""
    integ = sim.integrator
    integ.t, integ.q, integ.v = float(state["t"]), state["q"].copy(), state["v"].copy()
    return advance(sim, sim.case["time"]["t_end"], budget, echo)


def coulomb_term(sim):
    for term in sim.terms:
        if term.name == "coulomb":
            return term
    raise SystemExit("this scene has no Coulomb term")


def layer_crowding(scene, q: np.ndarray, k_e: float) -> dict:
    """Per position along the threads (n_per,): min/median closest other-thread node (m), max/median stiffness (N/m)."""
    x = scene.positions(q)[1:]
    charge = scene.charge[1:]
    thread = scene.node_thread[1:]
    nearest = np.empty(x.shape[0])
    stiffness = np.empty(x.shape[0])
    for start in range(0, x.shape[0], CHUNK):
        rows = slice(start, start + CHUNK)
        r = np.linalg.norm(x[rows, None, :] - x[None, :, :], axis=2)
        r[thread[rows, None] == thread[None, :]] = np.inf
        nearest[rows] = r.min(axis=1)
        stiffness[rows] = (k_e * np.abs(charge[rows, None] * charge[None, :]) / r ** 3).sum(axis=1)
    n_per = scene.nodes_per_thread
    nearest, stiffness = nearest.reshape(-1, n_per), stiffness.reshape(-1, n_per)
    return {"nearest_min": nearest.min(axis=0), "nearest_median": np.median(nearest, axis=0),
            "stiffness_max": stiffness.max(axis=0), "stiffness_median": np.median(stiffness, axis=0)}


def spider_block(sim, q: np.ndarray, layers: int) -> sp.csr_matrix:
    """Scaled Jacobian (free DOFs) of every pair between threads among the first ``layers`` nodes of each thread.

    Less the pairs the lean LU holds already (Coulomb's ``spider_layers``).
    """
    from gossamer_plugins.coulomb.near import along_threads
    from gossamer_plugins.coulomb.near import in_spider_crowd

    scene = sim.scene
    node = np.arange(1, scene.n_nodes)
    along = along_threads(scene, node)
    nodes, along = node[along < layers], along[along < layers]
    a, b = np.triu_indices(nodes.size, k=1)
    thread = scene.node_thread[nodes]
    in_lean = in_spider_crowd(thread[a], along[a], thread[b], along[b], getattr(coulomb_term(sim), "spider_layers", 0))
    cross = (thread[a] != thread[b]) & ~in_lean
    return pairs_block(sim, q, nodes[a[cross]], nodes[b[cross]])


def same_layer_block(sim, q: np.ndarray) -> sp.csr_matrix:
    """Scaled Jacobian (free DOFs) of every pair between threads at the same position along them."""
    n_per = sim.scene.nodes_per_thread
    ta, tb = np.triu_indices(sim.scene.n_threads, k=1)
    layer = np.arange(n_per)[:, None]
    return pairs_block(sim, q, (1 + ta * n_per + layer).ravel(), (1 + tb * n_per + layer).ravel())


def pairs_block(sim, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> sp.csr_matrix:
    """Scaled exact Coulomb Jacobian (free DOFs) of the node pairs (a, b), as the assembler scales its rows."""
    from gossamer_plugins.coulomb.near import pair_forces

    scene, assembler, coulomb = sim.scene, sim.assembler, coulomb_term(sim)
    nodes, local = np.unique(np.concatenate([a, b]), return_inverse=True)
    la, lb = local[: a.size].astype(np.int64), local[a.size:].astype(np.int64)
    x = np.ascontiguousarray(scene.positions(q)[nodes])
    qq = coulomb.k_e * scene.charge[a] * scene.charge[b]
    _, jac, _, _ = pair_forces(x, la, lb, qq, True)
    dofs = np.concatenate([scene.node_dofs(a), scene.node_dofs(b)], axis=1)
    rows_global = np.repeat(dofs, 6, axis=1).ravel()
    rows, cols = assembler.free_index[rows_global], assembler.free_index[np.tile(dofs, (1, 6)).ravel()]
    values = -jac.ravel() / assembler.row_scale[rows_global]
    keep = (rows >= 0) & (cols >= 0)
    n = assembler.n_free
    return sp.coo_matrix((values[keep], (rows[keep], cols[keep])), shape=(n, n)).tocsr()


def dof_label(scene, dof: int) -> str:
    """'node 1900 (thread 18, layer 99) z' or 'twist of edge 1899 (thread 18, layer 99)'."""
    if dof < 3 * scene.n_nodes:
        node = dof // 3
        layer = (node - 1) % scene.nodes_per_thread
        where = "spider" if node == 0 else f"thread {scene.node_thread[node]}, layer {layer}"
        return f"node {node} ({where}) {'xyz'[dof % 3]}"
    edge = dof - 3 * scene.n_nodes
    return f"twist of edge {edge} (thread {scene.edge_thread[edge]}, layer {edge % scene.nodes_per_thread})"


def largest(scene, assembler, values: np.ndarray, count: int = 3) -> str:
    """The ``count`` largest entries of a free-DOF vector, labelled."""
    top = np.argsort(-np.abs(values))[:count]
    return ", ".join(f"{dof_label(scene, int(assembler.free[i]))} {values[i]:.3g}" for i in top)


def gmres_count(operator, rhs, precondition, rtol: float, restart: int, max_it: int) -> tuple[int, float, np.ndarray]:
    """scipy GMRES on operator x = rhs with right-hand preconditioner solve; (iterations, true rel. residual, x)."""
    count = [0]

    def tick(_):
        count[0] += 1

    M = sla.LinearOperator(operator.shape, matvec=precondition)
    x, _ = sla.gmres(operator, rhs, M=M, rtol=rtol, restart=restart, maxiter=max(1, max_it // restart),
                     callback=tick, callback_type="pr_norm")
    relative = float(np.linalg.norm(operator @ x - rhs) / np.linalg.norm(rhs))
    return count[0], relative, x


def newton_operator(assembler, J, q: np.ndarray, step, rtol: float) -> sla.LinearOperator:
    """The whole Newton operator at q: the COO part J plus the terms' matrix-free action (at accuracy rtol)."""
    n = assembler.n_free
    return sla.LinearOperator((n, n), matvec=lambda u: J @ u + assembler.jacobian_action(q, step, u, rtol=rtol))


def step_systems(sim, state: dict, dt: float, spider_layers=(), full=False, newton=3, modes=False,
                 max_it=1000, echo=print, same_layer=False, restart=None, ring=False) -> list[dict]:
    """Newton systems of one step of ``dt`` from ``state``: per iteration the residual and each preconditioner's GMRES."""
    from gossamer.core.force_term import StepContext
    from gossamer.solve.stepping import predicted_state

    scene, assembler, solver = sim.scene, sim.assembler, sim.solver
    q_old, v_old = state["q"], state["v"]
    step = StepContext(t_old=float(state["t"]), dt=dt, q_old=q_old, v_old=v_old)
    q = predicted_state(scene, q_old, v_old, dt, sim.case["solver"]["predictor"])
    rtol, _, _, _ = solver.snes.getKSP().getTolerances()
    restart = restart or int(solver.options.get("ksp_gmres_restart", 100))
    n = assembler.n_free
    rows = []
    speed = np.linalg.norm(v_old[: 3 * scene.n_nodes].reshape(-1, 3), axis=1)
    fastest = int(np.argmax(speed))
    echo(f"fastest node {fastest} at {speed[fastest]:.3g} m/s: {speed[fastest] * dt * 1e3:.3g} mm in dt, "
         f"edges {scene.case['threads']['length'] / scene.nodes_per_thread * 1e3:.3g} mm long")
    for iteration in range(newton):
        residual, values = assembler.residual_and_jacobian(q, step)
        J = assembler.jacobian_matrix(values)
        P = assembler.jacobian_matrix(values, lean=True).tocsc()
        operator = newton_operator(assembler, J, q.copy(), step, solver.action_rtol)
        candidates = [("lean", P)] + [(f"lean + {k} spider layers", (P + spider_block(sim, q, k)).tocsc())
                                      for k in spider_layers] + ([("full", J.tocsc())] if full else [])
        if same_layer:
            candidates.append(("lean + same-layer pairs", (P + same_layer_block(sim, q)).tocsc()))
        if ring:
            candidates.append(("ring", None))
        row = {"iteration": iteration, "residual": float(np.abs(residual).max()), "solves": []}
        updates = []
        for label, matrix in candidates:
            t0 = time.perf_counter()
            if matrix is None:
                lu = ring_preconditioner(sim)
                lu.build(values, q)
                entries = lu.modes * lu.m ** 2
            else:
                lu = sla.splu(matrix, permc_spec="COLAMD")
                entries = int(lu.L.nnz + lu.U.nnz)
            factor_s = time.perf_counter() - t0
            its, relative, x = gmres_count(operator, -residual, lu.solve, rtol, restart, max_it)
            solve = {"preconditioner": label, "gmres": its, "relative_residual": relative,
                     "factor_entries": entries, "factor_s": round(factor_s, 3)}
            if modes:
                shifted = sla.LinearOperator((n, n), matvec=lambda y, lu=lu: operator @ lu.solve(y) - y)
                solve["outliers"] = np.sort_complex(sla.eigs(shifted, k=6, which="LM", tol=1e-3, maxiter=300,
                                                             return_eigenvectors=False))
            row["solves"].append(solve)
            updates.append(x)
        echo(f"newton {iteration}: |R| = {row['residual']:.3g} (largest: {largest(scene, assembler, residual)}); "
             + "; ".join(describe(solve) for solve in row["solves"]))
        rows.append(row)
        q = q.copy()
        q[assembler.free] += updates[0]                     # the lean LU's solution
    return rows


def ring_preconditioner(sim):
    """The simulation's ring preconditioner, made once."""
    from gossamer.solve.ring import RingPreconditioner

    if getattr(sim, "_ring", None) is None:
        sim._ring = RingPreconditioner(sim.assembler)
    return sim._ring


def crowd_unknowns(scene, assembler, layers: int) -> np.ndarray:
    """Free indices of the spider's crowd: the spider, the first ``layers`` nodes of every thread, their edges' twists."""
    from gossamer_plugins.coulomb.near import along_threads

    node = np.arange(scene.n_nodes)
    crowd = node[along_threads(scene, node) < layers]
    edges = np.flatnonzero(np.isin(scene.edge_nodes[:, 1], crowd[crowd > 0]))
    dofs = np.concatenate([(3 * crowd[:, None] + np.arange(3)).ravel(), 3 * scene.n_nodes + edges])
    free = assembler.free_index[dofs]
    return free[free >= 0]


def local_trial(assembler, step, q, crowd, update, residual, damped: bool, halvings: int = 8):
    """(q, residual, values) after the crowd's update, halved while that does not lower its residual's 2-norm.

    Undamped: the full update, whatever it does. None when every halving failed.
    """
    from gossamer import RunFailure

    before = np.linalg.norm(residual[crowd])
    for k in range(halvings + 1 if damped else 1):
        trial = q.copy()
        trial[assembler.free[crowd]] += update / 2.0 ** k
        try:
            new_residual, values = assembler.residual_and_jacobian(trial, step)
        except RunFailure:                              # a non-finite state: shorter
            continue
        if not damped or np.linalg.norm(new_residual[crowd]) < before:
            return trial, new_residual, values
    return None


def eliminate_step(sim, state: dict, dt: float, layers: int, local: int = 8, newton: int = 6,
                   local_rtol: float = 1e-3, echo=print, pairs: bool = False,
                   damped: bool = False) -> tuple[list[dict], np.ndarray]:
    """One step of ``dt`` from ``state`` by Newton with nonlinear elimination of the spider's crowd.

    Before each Newton iteration the crowd (``crowd_unknowns``) is solved with
    the rest held, by up to ``local`` Newton iterations on its block of the
    COO Jacobian (with ``pairs``, plus every pair between its threads that
    the COO part leaves to the matrix-free action, ``spider_block``; sparse
    LU; with ``damped``, each update halved until the crowd's residual
    falls, ``local_trial``), until its largest residual is below
    ``local_rtol`` times the rest's; then the whole Newton update comes from
    GMRES on the lean LU, as ``step_systems``. ``layers`` = 0: plain Newton.
    Each local iteration evaluates the whole residual here (the crowd's own
    would need a few per cent of the pairs), so only the iteration counts
    tell. Per Newton iteration: the largest residual of the crowd and of
    the rest, and the local iterations taken; and the last iterate (full DOFs).
    """
    from gossamer.core.force_term import StepContext
    from gossamer.solve.stepping import predicted_state

    scene, assembler, solver = sim.scene, sim.assembler, sim.solver
    step = StepContext(t_old=float(state["t"]), dt=dt, q_old=state["q"], v_old=state["v"])
    q = predicted_state(scene, state["q"], state["v"], dt, sim.case["solver"]["predictor"])
    crowd = crowd_unknowns(scene, assembler, layers)
    rest = np.setdiff1d(np.arange(assembler.n_free), crowd)
    rtol, rows = solver.snes.getKSP().getTolerances()[0], []
    for iteration in range(newton):
        residual, values = assembler.residual_and_jacobian(q, step)
        row = {"iteration": iteration, "crowd": float(np.abs(residual[crowd]).max(initial=0.0)),
               "rest": float(np.abs(residual[rest]).max()), "local": 0}
        if max(row["crowd"], row["rest"]) <= solver.ftol:
            row["after_local"] = max(row["crowd"], row["rest"])
            rows.append(row)
            echo(f"newton {iteration}: |R| crowd {row['crowd']:.3g}, rest {row['rest']:.3g}: converged")
            break
        taken = 0
        while layers and taken < local and row["crowd"] > 0 and \
                np.abs(residual[crowd]).max() > local_rtol * np.abs(residual[rest]).max():
            whole = assembler.jacobian_matrix(values) + (spider_block(sim, q, layers) if pairs else 0)
            block = whole.tocsr()[crowd][:, crowd].tocsc()
            update = sla.spsolve(block, -residual[crowd])
            trial = local_trial(assembler, step, q, crowd, update, residual, damped)
            if trial is None:
                break                                  # no halving of the update lowered the crowd's residual
            q, residual, values = trial
            taken += 1
        row.update(local=taken, after_local=float(np.abs(residual).max()))
        rows.append(row)
        echo(f"newton {iteration}: |R| crowd {row['crowd']:.3g}, rest {row['rest']:.3g}; {taken} local "
             f"iterations, then |R| = {row['after_local']:.3g}")
        if not np.isfinite(row["after_local"]) or row["after_local"] <= solver.ftol:
            break
        J, P = assembler.jacobian_matrix(values), assembler.jacobian_matrix(values, lean=True).tocsc()
        operator = newton_operator(assembler, J, q.copy(), step, solver.action_rtol)
        row["gmres"], _, x = gmres_count(operator, -residual, sla.splu(P, permc_spec="COLAMD").solve, rtol, 100, 300)
        q = q.copy()
        q[assembler.free] += x
    return rows, q


def march_eliminating(sim, state: dict, budget: float, layers: int, damped: bool = True, target: int = 6,
                      max_steps: int | None = None, echo=print) -> dict:
    """March from ``state`` for ``budget`` wall s by ``eliminate_step``: the Newton rule (dt scaled by
    sqrt(target / iterations), between 1/2 and 2; dt / 4 on failure), starting at dt = 1.5e-5 s.

    Returns the t reached, the state, and the steps, rejected tries and Newton, local and GMRES
    iterations (rejected tries included)."""
    from gossamer import RunFailure
    from gossamer.core.force_term import StepContext

    t, q, v, dt = float(state["t"]), state["q"].copy(), state["v"].copy(), 1.5e-5
    done = {"steps": 0, "rejected": 0, "newton": 0, "local": 0, "gmres": 0}
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < budget and (max_steps is None or done["steps"] < max_steps):
        try:
            rows, q_new = eliminate_step(sim, {"t": t, "q": q, "v": v}, dt, layers, newton=10,
                                         echo=lambda _: None, damped=damped)
            accepted = rows[-1]["after_local"] <= sim.solver.ftol
        except (RunFailure, RuntimeError):
            rows, accepted = [], False
        newton = sum("gmres" in row for row in rows)
        done["newton"] += newton
        done["local"] += sum(row["local"] for row in rows)
        done["gmres"] += sum(row.get("gmres", 0) for row in rows)
        if not accepted:
            done["rejected"] += 1
            dt /= 4.0
            continue
        step = StepContext(t_old=t, dt=dt, q_old=q, v_old=v)
        for term in sim.terms:
            term.accept_step(q_new, step)
        v, q, t = (q_new - q) / dt, q_new, t + dt
        done["steps"] += 1
        echo(f"t={t:.4g} s dt={dt:.3g} s newton={newton} local={sum(row['local'] for row in rows)} "
             f"wall={time.perf_counter() - t0:.0f} s")
        dt *= float(np.clip(np.sqrt(target / max(newton, 1)), 0.5, 2.0))
    done.update(t=t, q=q, v=v, wall_s=time.perf_counter() - t0)
    return done


def describe(solve: dict) -> str:
    text = (f"{solve['preconditioner']}: {solve['gmres']} GMRES (rel. residual {solve['relative_residual']:.1e}, "
            f"{solve['factor_entries']:,} LU entries)")
    if "outliers" in solve:
        text += f", outliers of J P^-1 - 1 {np.round(solve['outliers'], 2)}"
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/hard_steps.py")
    parser.add_argument("command", choices=("march", "resume", "layers", "step", "eliminate", "eliminate-march"))
    parser.add_argument("scene")
    parser.add_argument("rest", nargs="+", help="march: T_STOP FILE; resume: FILE BUDGET; layers: FILE; "
                        "step, eliminate: FILE DT; eliminate-march: FILE BUDGET")
    parser.add_argument("--crowd-layers", type=int, default=6, help="eliminate: the crowd's layers (0: none)")
    parser.add_argument("--local", type=int, default=8, help="eliminate: local iterations at most")
    parser.add_argument("--damped", action="store_true", help="eliminate: halve local updates that do not help")
    parser.add_argument("--crowd-pairs", action="store_true",
                        help="eliminate: the crowd's block also holds its far pairs between threads")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--spider-layers", default="", help="comma-separated K values for the step command")
    parser.add_argument("--full", action="store_true", help="step: also the full LU")
    parser.add_argument("--modes", action="store_true", help="step: also the outlying eigenvalues of J P^-1")
    parser.add_argument("--same-layer", action="store_true", help="step: also the lean LU plus every same-layer pair")
    parser.add_argument("--ring", action="store_true", help="step: also the ring preconditioner")
    parser.add_argument("--restart", type=int, default=None, help="step: GMRES restart (default: the solver's)")
    parser.add_argument("--max-it", type=int, default=1000, help="step: GMRES iterations at most")
    parser.add_argument("--newton", type=int, default=3)
    parser.add_argument("--verbose", action="store_true", help="resume: one line per step")
    parser.add_argument("--save", default=None, help="resume: save the state reached to this file")
    args = parser.parse_args(argv)
    sim = build(args.scene, args.set)
    if args.command == "march":
        t_stop, path = float(args.rest[0]), args.rest[1]
        np.savez(path, **march(sim, t_stop))
        return 0
    state = dict(np.load(args.rest[0]))
    if args.command == "resume":
        done = resume(sim, state, float(args.rest[1]), echo=print if args.verbose else (lambda _: None))
        print(f"t {done['t_start']:.4g} -> {done['t']:.4g} s in {done['wall_s']:.0f} s: {done['steps']} steps, "
              f"{done['rejected']} rejected, {done['newton']} Newton and {done['gmres']} GMRES iterations")
        if args.save:
            np.savez(args.save, **state_of(sim.integrator))
        return 0
    if args.command == "layers":
        table = layer_crowding(sim.scene, state["q"], coulomb_term(sim).k_e)
        print(f"t = {float(state['t']):.4g} s")
        print("layer  closest other thread min / median (mm)  stiffness max / median (N/m)")
        for j in range(sim.scene.nodes_per_thread):
            print(f"{j:5d}  {1e3 * table['nearest_min'][j]:10.3f} / {1e3 * table['nearest_median'][j]:.3f}"
                  f"  {table['stiffness_max'][j]:14.3g} / {table['stiffness_median'][j]:.3g}")
        return 0
    if args.command == "eliminate-march":
        done = march_eliminating(sim, state, float(args.rest[1]), args.crowd_layers, args.damped,
                                 echo=print if args.verbose else (lambda _: None))
        print(f"t {float(state['t']):.4g} -> {done['t']:.4g} s in {done['wall_s']:.0f} s: {done['steps']} steps, "
              f"{done['rejected']} rejected, {done['newton']} Newton, {done['local']} local and {done['gmres']} "
              f"GMRES iterations")
        return 0
    if args.command == "eliminate":
        eliminate_step(sim, state, float(args.rest[1]), args.crowd_layers, args.local, args.newton,
                       pairs=args.crowd_pairs, damped=args.damped)
        return 0
    layers = [int(k) for k in args.spider_layers.split(",") if k]
    step_systems(sim, state, float(args.rest[1]), layers, args.full, args.newton, args.modes, args.max_it,
                 same_layer=args.same_layer, restart=args.restart, ring=args.ring)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
