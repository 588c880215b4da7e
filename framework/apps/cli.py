"""Command line: ``gossamer run | plugins | ...``.

Each sub-command is a function ``add_<name>(subparsers)`` that declares its
arguments and sets ``func``; ``SUBCOMMANDS`` lists them in help order. PETSc
options (prefix ``-gossamer_``) pass through to PETSc.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path

from gossamer.core.errors import GossamerError


def cmd_run(args) -> int:
    from gossamer.core.case import load_case
    from gossamer.drivers.simulation import Simulation, default_out_dir

    case = load_case(args.case, args.set or [])
    out = Path(args.out) if args.out else default_out_dir(args.case)
    simulation = Simulation(case, out, echo=not args.quiet)
    summary = simulation.run(resume=args.resume)
    if summary.get("mode") == "terminal":
        v_bar = summary["v_bar"]
        found = "terminal state in" if summary["status"] == "finished" else "no terminal state after"
        print(f"{summary['status']}: {found} {summary['steps']} pseudo-time steps "
              f"({summary['rejected_steps']} rejected, {summary['newton_iterations']} Newton iterations), "
              f"wall {summary['wall_time']:.2f} s; vz={summary['final_velocity'][2]:.9g} m/s"
              + (f", v_bar={v_bar:.6g}" if v_bar is not None else "")
              + f", tip spread {summary['tip_spread']:.6g} l_t -> {out}")
    else:
        print(f"{summary['status']}: t={summary['t_end']:.6g} s in {summary['steps']} steps "
              f"({summary['rejected_steps']} rejected, {summary['newton_iterations']} Newton iterations), "
              f"wall {summary['wall_time']:.2f} s; spider z={summary['final_position'][2]:.6g} m, "
              f"vz={summary['final_velocity'][2]:.6g} m/s -> {out}")
    if args.render:
        from gossamer.apps.render import render_run

        render_run(out)
    return 0 if summary["status"] == "finished" else 1


def cmd_plugins(args) -> int:
    """List force terms and field models; with --verbose also the hook reference and every key."""
    import inspect
    import textwrap
    from importlib.metadata import entry_points

    from gossamer.core import hookspecs
    from gossamer.core.registry import GROUP, build_registry

    registry = build_registry()
    verbose = getattr(args, "verbose", False)

    def keys(spec):
        return ", ".join(f"{k} [{s.unit}] = {s.default!r}" for k, s in spec.items()) or "(none)"

    def doc(obj, indent):
        text = inspect.getdoc(obj) or ""
        return textwrap.indent(text, " " * indent) if text else ""

    def key_table(spec, indent):
        if not spec:
            return [" " * indent + "(none)"]
        rows = []
        for name, key in spec.items():
            kind = key.kind + (f" ({'/'.join(key.choices)})" if key.choices else "")
            rows.append(" " * indent + f"{name}  {kind}, {key.unit}, default {key.default!r}: {key.doc}")
        return rows

    if not verbose:
        print("force terms:")
        for name, cls in sorted(registry.forces.items()):
            auto = "" if cls.automatic else " (only via [plugins] extra)"
            print(f"  {name:16s} {cls.description}{auto}")
            print(f"  {'':16s} options: {keys(cls.options)}   from: {registry.origin['force:' + name]}")
        print("field models:")
        for name, cls in sorted(registry.fields.items()):
            print(f"  {name:16s} {cls.description}")
            print(f"  {'':16s} parameters: {keys(cls.parameters)}   from: {registry.origin['field:' + name]}")
        print("(gossamer plugins --verbose: the hooks, and every key with its meaning)")
        return 0

    # Which installed distribution provides each entry point (plugin name).
    dists = {}
    for point in entry_points(group=GROUP):
        dist = getattr(point, "dist", None)
        dists[point.name] = f"{dist.name} {dist.version}" if dist is not None else "?"

    def origin(kind, name, cls):
        plugin = registry.origin[f"{kind}:{name}"]
        where = f"plugin '{plugin}'"
        if plugin in dists:
            where += f", package {dists[plugin]}"
        return f"{where}, class {cls.__module__}.{cls.__qualname__}"

    print("HOOKS (gossamer.core.hookspecs; implement them with @gossamer.hookimpl)")
    print(doc(hookspecs, 2))
    for name, spec in inspect.getmembers(hookspecs, inspect.isfunction):
        if name.startswith("gossamer_"):
            print()
            print(f"  {name}{inspect.signature(spec)}")
            print(doc(spec, 6))
    print()
    print(f"FORCE TERMS ({len(registry.forces)}; a case configures one in [plugins.<name>])")
    for name, cls in sorted(registry.forces.items()):
        print()
        print(f"  {name}: {cls.description}")
        print(f"      from: {origin('force', name, cls)}")
        chosen = ("automatically, unless the scene leaves it out or [plugins] disable names it"
                  if cls.automatic else "only when a case names it in [plugins] extra")
        print(f"      active: {chosen}")
        print(f"      Jacobian: {'exact (has_jacobian = True)' if cls.has_jacobian else 'none (constant force)'}")
        if cls.__doc__:
            print(doc(cls, 6))
        print(f"      options [plugins.{name}]:")
        print("\n".join(key_table(cls.options, 8)))
    print()
    print(f"FIELD MODELS ({len(registry.fields)}; a case selects one with [field] model = \"<name>\")")
    for name, cls in sorted(registry.fields.items()):
        print()
        print(f"  {name}: {cls.description}")
        print(f"      from: {origin('field', name, cls)}")
        if cls.__doc__:
            print(doc(cls, 6))
        print("      parameters (other keys of [field]):")
        print("\n".join(key_table(cls.parameters, 8)))
    return 0


def add_run(sub):
    run = sub.add_parser("run", help="run one case file")
    run.add_argument("case", help="case file (TOML)")
    run.add_argument("--out", help="run directory (default runs/<case name>)")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override a case key (repeatable), value in TOML syntax")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    run.add_argument("--render", action="store_true", help="render pictures and an animation at the end")
    run.add_argument("--resume", action="store_true",
                     help="continue from the run directory's checkpoint (written at every output time)")
    run.set_defaults(func=cmd_run)


def add_plugins(sub):
    plugins = sub.add_parser("plugins", help="list force terms and field models",
                             description="List the installed force terms and field models (entry-point "
                                         "group 'gossamer') with their options.")
    plugins.add_argument("--verbose", "-v", action="store_true",
                         help="also print the hook reference (the hookspec docstrings), where each plugin "
                              "comes from, and every configuration key with type, unit, default and meaning")
    plugins.set_defaults(func=cmd_plugins)


SUBCOMMANDS = [add_run, add_plugins]
# Sub-commands that live in their own module gossamer.apps.<name>, each with add_command(subparsers).
COMMAND_MODULES = ["render", "sweep", "plot", "convergence"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gossamer", description="Ballooning-spider simulations",
                                epilog="environment: GOSSAMER_VECTOR_WIDTH=auto (the default: 512-bit vectors "
                                       "where the processor has AVX-512 and the case has 1,000 charged nodes "
                                       "or more), 512 or 256 (docs/engine.md, 'Vector width'); GOSSAMER_THREADS=N threads for the "
                                       "compiled kernels (default: every core, shared among a campaign's ranks)")
    sub = p.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(f"gossamer.apps.{name}") is not None:
            importlib.import_module(f"gossamer.apps.{name}").add_command(sub)
    return p


def main(argv=None) -> int:
    args, rest = parser().parse_known_args(argv)
    # PETSc options: -gossamer_<name> [value]; a value is a word that does not start with '-'.
    petsc_args, unknown = [], []
    for i, word in enumerate(rest):
        if word.startswith("-gossamer_") or (petsc_args and i > 0 and rest[i - 1].startswith("-gossamer_")
                                              and not word.startswith("-")):
            petsc_args.append(word)
        else:
            unknown.append(word)
    if unknown:
        print(f"gossamer: unknown arguments {' '.join(unknown)} (PETSc options take the prefix "
              f"-gossamer_, e.g. -gossamer_snes_monitor)", file=sys.stderr)
        return 2
    from gossamer.solve.petsc import init_petsc

    try:
        init_petsc(petsc_args)
        return args.func(args)
    except GossamerError as error:
        print(f"gossamer: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
