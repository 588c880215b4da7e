"""A tiny ballooning case as TOML text, shared by the tests that drive the command line."""


def tiny_case(count=2, nodes=6, every=0.01, vtk=True, dt_initial=None, t_end=0.05) -> str:
    """Threads of 5 cm, 1 nC at the tips, still air, the Morley field."""
    lines = ["[threads]", f"count = {count}", f"nodes = {nodes}", "length = 0.05",
             "[charge]", "total = 1e-9", 'distribution = "tip"', "[air]", "[field]", 'model = "morley"',
             "[time]", f"t_end = {t_end}"]
    if dt_initial is not None:
        lines.append(f"dt_initial = {dt_initial}")
    lines += ["[output]", f"every = {every}"]
    if not vtk:
        lines.append("vtk = false")
    return "\n".join(lines) + "\n"
