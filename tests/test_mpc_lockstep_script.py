"""experiments/mpc_lockstep.py as a user runs it (a subprocess, 2 robots x 0.5 s), and its summary."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import mpc_lockstep as script  # noqa: E402


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_command_prints_and_writes_a_row_per_rule(tmp_path, dtype):
    out = tmp_path / "lockstep.json"
    run = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "mpc_lockstep.py"), "--robots", "2",
                          "--duration", "0.5", "--stall-checks", "8", "--dtype", dtype, "--json", str(out)],
                         capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = run.stdout.strip().splitlines()
    assert lines[0].startswith(f"task push_recovery, 2 held-out robots x 0.5 s, k 0.03, {dtype}")
    assert lines[1].split() == list(script.COLUMNS)
    assert lines[2].split()[:2] == ["8", "1"]
    saved = json.loads(out.read_text())
    assert saved["dtype"] == dtype and saved["max_iter"] == 4000 and len(saved["rows"]) == 1
    row = saved["rows"][0]
    assert set(row) == set(script.COLUMNS) and row["stall_checks"] == 8 and row["park"] == 1
    # 25 periods of 2 robots: every solve runs at least one check of 25 iterations, and the batch's slowest
    # a period is at least its mean member.
    assert 25 <= row["iterations_mean"] <= row["slowest_mean"] <= 4000
    assert row["run_s"] > 0 and row["compile_s"] > 0 and 0 <= row["wbc_fallback"] <= 1


def test_the_summary_counts_what_the_batch_waits_for():
    class Diagnostics:
        mpc_iterations = np.array([[25, 4000, 50], [75, 100, 50]])
        wbc_qp_iterations = np.array([[0, 0, 10], [0, 0, 0]])

    class Trace:
        diagnostics = Diagnostics
        fallen = np.array([[False, True, True], [False, False, False]])

    s = script.lockstep(Trace, 4000)
    assert s["fallen"] == 1 and s["slowest_mean"] == pytest.approx((75 + 4000 + 50) / 3)
    assert s["iterations_mean"] == pytest.approx(4300 / 6) and s["iterations_upright_mean"] == pytest.approx(75)
    assert s["slowest_at_max"] == pytest.approx(1 / 3) and s["wbc_fallback"] == pytest.approx(1 / 6)
    # Robot 0 fell in period 1: the MPC of period 2 is its only one after the fall.
    assert s["after_fall_mean"] == pytest.approx(50) and s["wbc_fallback_any"] == pytest.approx(1 / 3)


def test_bad_input_is_refused(capsys):
    for flag, bad in (("--stall-checks", "-1"), ("--robots", "0")):
        with pytest.raises(SystemExit):
            script.build_parser().parse_args([flag, bad])
    with pytest.raises(SystemExit) as stop:
        script.main(["--park", "2"])
    assert stop.value.code == 2 and "argument --park: 1 and/or 0, got 2" in capsys.readouterr().err
