"""The jaxmpc command line: figures, JSON output and one-line errors."""

import json
import subprocess
import sys

import pytest

from jaxmpc import cli


def test_walk_prints_a_summary_and_writes_json(tmp_path, capsys):
    """Four robots (the batch of tests/test_closed_loop.py, so one compiled program serves both)."""
    out, plot = tmp_path / "walk.json", tmp_path / "walk.png"
    argv = ["walk", "--robots", "4", "--duration", "0.5", "--json", str(out), "--plot", str(plot), "--no-progress"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    for label in ("robots", "simulated seconds", "vx error", "falls", "QP failures", "wall time", "real-time factor"):
        assert label in printed
    figures = json.loads(out.read_text())
    assert figures["robots"] == 4 and figures["falls"] == 0
    assert abs(figures["sim_seconds"] - 0.5) < 1e-9
    assert plot.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "argv, argument",
    [
        (["walk", "--duration", "-1"], "--duration"),
        (["walk", "--robots", "0"], "--robots"),
        (["walk", "--gait", "moonwalk"], "--gait"),
        (["walk", "--profile", "zigzag"], "--profile"),
        (["walk", "--mpc-weights", "stiff"], "--mpc-weights"),
    ],
)
def test_bad_arguments_exit_with_one_line(argv, argument):
    proc = subprocess.run([sys.executable, "-m", "jaxmpc.cli", *argv], capture_output=True, text=True)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert argument in lines[0] and "Traceback" not in proc.stderr
    assert "choose one of" in lines[0] or "positive" in lines[0]


def test_every_subcommand_has_help():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert p.format_help()
