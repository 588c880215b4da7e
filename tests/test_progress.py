"""Progress: a live bar on a terminal (tested in a pseudo-terminal), plain lines in captured output."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys

CASE = """[threads]
count = 1
nodes = 10
length = 0.05
[air]
[charge]
total = 1e-9
[field]
model = "uniform"
E0 = 1e4
[time]
t_end = 0.3
dt_max = 0.001
[output]
vtk = false
progress = 0.01
"""


def in_a_terminal(command, env) -> str:
    """Run ``command`` with its stdin, stdout and stderr on a pseudo-terminal; what it wrote there."""
    main, child = pty.openpty()
    process = subprocess.Popen(command, stdin=child, stdout=child, stderr=child, env=env, close_fds=True)
    os.close(child)
    chunks = []
    while True:
        ready, _, _ = select.select([main], [], [], 120)
        if not ready:
            break
        try:
            data = os.read(main, 65536)
        except OSError:        # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    process.wait(timeout=120)
    os.close(main)
    assert process.returncode == 0, b"".join(chunks).decode(errors="replace")
    return b"".join(chunks).decode(errors="replace")


def environment():
    return {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_COMM_WORLD", "PMI", "PMIX"))}


def test_a_run_on_a_terminal_shows_a_live_bar(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(CASE)
    text = in_a_terminal([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out", str(tmp_path / "run")],
                         environment())
    assert "run:" in text and "\r" in text                  # the bar, redrawn in place
    assert "t=0.3/0.3 s" in text and "newton=" in text      # its last state: t against t_end, the step
    assert "/0.3 s  dt=" not in text                        # no plain progress lines besides the bar


def test_captured_output_gets_plain_lines_and_quiet_gets_none(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(CASE)
    base = [sys.executable, "-m", "gossamer.apps.cli", "run", str(case)]
    done = subprocess.run(base + ["--out", str(tmp_path / "a")], capture_output=True, text=True, env=environment())
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr and "t=" in done.stderr and "/0.3 s  dt=" in done.stderr
    quiet = subprocess.run(base + ["--out", str(tmp_path / "b"), "--quiet"], capture_output=True, text=True,
                           env=environment())
    assert quiet.returncode == 0 and "t=" not in quiet.stderr


def test_a_sweep_on_a_terminal_shows_its_cases_done_failed_and_left(tmp_path):
    (tmp_path / "base.toml").write_text(CASE)
    sweep = tmp_path / "s.sweep.toml"
    sweep.write_text('[sweep]\nbase = "base.toml"\n[sweep.parameters]\n"charge.total" = [1e-9, 2e-9, 3e-9]\n')
    text = in_a_terminal([sys.executable, "-m", "gossamer.apps.cli", "sweep", str(sweep), "--out", str(tmp_path / "c")],
                         environment())
    assert "3/3 cases" in text and "failed 0" in text and "left" in text
    assert "sweep: campaign complete" in text                 # the closing line stays, above the bar
