"""The commands the README shows, run as a user runs them: subprocesses at small sizes.

Each test types a ``jaxmpc`` command line and checks what it prints (stdout: the results; stderr:
notices, warnings, progress) and what it writes. The subprocesses share one persistent
compilation cache (``JAXMPC_CACHE_DIR``, a folder of this module), so a program compiled by
one command is loaded by the next: the walk of ``--rrd`` and ``--dtype float32`` is the same
program, and so are the three sweeps of the interruption test.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from rerun.chunk import RrdReader

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """The commands' environment: a fresh persistent cache, and conftest's XLA setting (most optimisations
    off: compilation dominates these runs)."""
    cache = tmp_path_factory.mktemp("jax_cache")
    return dict(os.environ, JAXMPC_CACHE_DIR=str(cache), PYTHONUNBUFFERED="1")


@pytest.fixture(scope="module")
def user_env(env):
    """``env`` with XLA's full optimisation, as a user's command compiles: for the default walk and the
    float32 tuning (the run whose float32 arithmetic once gave a NaN gradient)."""
    env = dict(env)
    env.pop("JAX_DISABLE_MOST_OPTIMIZATIONS", None)
    return env


def jaxmpc(args, env, cwd, timeout=1500, check=True):
    """Run ``jaxmpc ARGS`` as a user would (the installed entry point's module), return the process."""
    proc = subprocess.run([sys.executable, "-m", "jaxmpc.cli", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc


def _no_noise(proc):
    assert "Failed to import" not in proc.stdout + proc.stderr, "library import noise"
    assert "Traceback" not in proc.stderr


def _entities(path):
    store = RrdReader(str(path)).stream().collect()
    return {chunk.entity_path for chunk in store.stream().to_chunks()}


def test_walk_writes_its_table_plot_recording_and_json(user_env, tmp_path):
    out = tmp_path / "out"
    proc = jaxmpc(["walk", "--robots", "1", "--duration", "0.4", "--profile", "turn", "--rrd", str(out / "walk.rrd"),
                   "--plot", str(out / "plots" / "walk.png"), "--json", str(out / "walk.json"), "--no-progress"],
                  user_env, tmp_path)
    _no_noise(proc)
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("gait walking_trot, profile turn, MPC weights seed, float32")
    figures = json.loads((out / "walk.json").read_text())
    assert figures["robots"] == 1 and figures["falls"] == 0 and figures["dtype"] == "float32"
    assert any(line.split()[:2] == ["falls", "0"] for line in lines)
    assert any(line.split()[:3] == ["vx", "error", "[m/s]"] and np.isfinite(float(line.split()[3])) for line in lines)
    assert ["rerun", "recording", str(out / "walk.rrd")] in [line.split() for line in lines]
    assert "warning: the run ends at 0.4 s, before its velocity profile reaches its last command" in proc.stderr
    assert (out / "plots" / "walk.png").read_bytes()[:4] == b"\x89PNG"
    entities = _entities(out / "walk.rrd")
    for e in ("/world/robot_0/links/base_link", "/world/robot_0/footsteps", "/world/robot_0/forces",
              "/world/robot_0/mpc_prediction", "/world/robot_0/swing/target", "/world/robot_0/feet",
              "/plots/velocity/robot_0/measured", "/plots/velocity/robot_0/commanded",
              "/plots/com_height/robot_0", "/plots/base_height/robot_0"):
        assert e in entities, (e, sorted(entities))


def test_walk_in_float64(env, tmp_path):
    proc = jaxmpc(["walk", "--robots", "1", "--duration", "0.2", "--dtype", "float64", "--plot", "", "--json",
                   "w.json", "--no-progress"], env, tmp_path)
    figures = json.loads((tmp_path / "w.json").read_text())
    assert figures["dtype"] == "float64" and figures["falls"] == 0 and np.isfinite(figures["vx_error_mean"])
    assert "velocity plot" not in proc.stdout


def test_walk_go2_in_float64(env, tmp_path):
    proc = jaxmpc(["walk", "--robot", "go2", "--robots", "1", "--duration", "0.2", "--dtype", "float64", "--plot", "",
                   "--json", "w.json", "--no-progress"], env, tmp_path)
    _no_noise(proc)
    assert proc.stdout.splitlines()[0].startswith("gait walking_trot, profile forward, MPC weights seed, float64, go2, "
                                                  "perfect estimator")
    figures = json.loads((tmp_path / "w.json").read_text())
    assert figures["robot"] == "go2" and figures["falls"] == 0 and figures["safety_steps"] == 0
    assert 0.0 < figures["tau_peak"] <= 45.43 and figures["height_error_max"] < 0.02


def test_walk_with_the_estimator(env, tmp_path):
    """The controller fed by the complementary estimator (IMU and encoders) walks; the printed
    errors are the truth's."""
    proc = jaxmpc(["walk", "--robots", "1", "--duration", "0.2", "--estimator", "complementary", "--plot", "",
                   "--json", "w.json", "--no-progress"], env, tmp_path)
    _no_noise(proc)
    assert proc.stdout.splitlines()[0].startswith("gait walking_trot, profile forward, MPC weights seed, float32, solo12, "
                                                  "complementary estimator")
    figures = json.loads((tmp_path / "w.json").read_text())
    assert figures["estimator"] == "complementary" and figures["falls"] == 0 and figures["safety_steps"] == 0
    assert np.isfinite(figures["vx_error_mean"]) and figures["height_error_max"] < 0.05


def test_walk_refuses_a_bad_output_before_simulating(env, tmp_path):
    (tmp_path / "file").write_text("")
    t0 = time.perf_counter()
    proc = jaxmpc(["walk", "--plot", str(tmp_path / "file" / "p.png")], env, tmp_path, check=False)
    assert proc.returncode == 2 and time.perf_counter() - t0 < 30, "refused while parsing, before any compilation"
    assert proc.stderr.strip().splitlines() == [
        f"jaxmpc walk: error: argument --plot: cannot write '{tmp_path / 'file' / 'p.png'}': "
        f"'{tmp_path / 'file'}' is not a writable folder"]


SWEEP = ["sweep", "--param", "footsteps.k_feedback=0,0.02,0.04,0.06,0.08,0.1,0.12,0.14", "--vx", "0.3",
         "--duration", "0.4", "--t-start", "0.1", "--t-ramp", "0.2", "--chunk", "1", "--no-progress"]


N_SWEPT = 8
"""Runs of SWEEP, one per chunk: once compiled a run takes a fraction of a second, and with 4 the sweep once
finished before the interruption reached it."""


def _rows(folder):
    return pd.read_csv(folder / "results.csv", dtype={"run_id": str}).sort_values("run_id").reset_index(drop=True)


def test_a_sweep_interrupted_and_resumed_equals_an_uninterrupted_one(env, tmp_path):
    interrupted = tmp_path / "interrupted"
    args = SWEEP + ["--out", str(interrupted)]
    proc = subprocess.Popen([sys.executable, "-m", "jaxmpc.cli", *args], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = interrupted / "results.csv"
    deadline = time.time() + 1500
    while time.time() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    saved = len(_rows(interrupted))
    assert 1 <= saved < N_SWEPT
    assert last == (f"jaxmpc sweep: interrupted; {saved} finished runs are saved in {results}. "
                    f"Resume with: jaxmpc {' '.join(args)}")
    assert "Traceback" not in err

    resumed = jaxmpc(args + ["--chunk", "2", "--json", "resumed.json"], env, tmp_path)
    figures = json.loads((tmp_path / "resumed.json").read_text())
    assert (figures["skipped"], figures["computed"], figures["runs"]) == (saved, N_SWEPT - saved, N_SWEPT)
    assert f"skipped {saved}" in resumed.stdout
    assert f"note: {interrupted} keeps its chunk of 1 runs (asked 2)" in resumed.stderr

    whole = tmp_path / "whole"
    jaxmpc(SWEEP + ["--out", str(whole)], env, tmp_path)
    pd.testing.assert_frame_equal(_rows(interrupted), _rows(whole), check_exact=True)


def test_a_sweep_shorter_than_its_ramp_warns_and_plots_only_needs_results(env, tmp_path):
    proc = jaxmpc(SWEEP + ["--t-ramp", "0.5", "--max-chunks", "1", "--out", "short"], env, tmp_path)
    assert ("warning: the runs end at 0.4 s, before the command ramp reaches its target at 0.6 s (t_start 0.1 + "
            "t_ramp 0.5)") in proc.stderr
    assert f"remaining {N_SWEPT - 1}" in proc.stdout
    proc = jaxmpc(["sweep", "--out", "empty", "--plots-only"], env, tmp_path, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "jaxmpc sweep: error: --plots-only: no results.csv in --out 'empty'"


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_tune_moves_its_leaf_with_a_finite_gradient(env, user_env, tmp_path, dtype):
    out = tmp_path / "tune"
    proc = jaxmpc(["tune", "--steps", "1", "--robots", "2", "--duration", "0.2", "--dtype", dtype, "--out", str(out),
                   "--no-progress"], user_env if dtype == "float32" else env, tmp_path)
    _no_noise(proc)
    figures = json.loads((out / "tune.json").read_text())
    k0, k1 = figures["initial"]["values"]["footsteps.k_feedback"], figures["final"]["values"]["footsteps.k_feedback"]
    grads = [e["grad"]["footsteps.k_feedback"] for e in figures["history"]]
    assert all(np.isfinite(grads)) and np.isfinite(k1) and k1 != k0
    history = pd.read_csv(out / "history.csv")
    assert list(history.step) == [0, 1] and np.isfinite(history.loss).all()
    assert "footsteps.k_feedback" in proc.stdout and "nan" not in proc.stdout.lower()


def test_benchmarks_print_their_tables(env, tmp_path):
    qp = jaxmpc(["bench", "qp", "--horizon", "4", "--problems", "3", "--batch-sizes", "1,2", "--repeats", "1",
                 "--forms", "condensed", "--json", "qp.json"], env, tmp_path)
    assert "OSQP" in qp.stdout and json.loads((tmp_path / "qp.json").read_text())["forms"]
    rbd = jaxmpc(["bench", "rbd", "--batch-sizes", "2", "--device", "cpu", "--min-time", "0.01", "--pinocchio-states",
                  "3"], env, tmp_path)
    assert "pinocchio" in rbd.stdout
    rollout = jaxmpc(["bench", "rollout", "--batch", "1", "--cpu-mujoco", "--seconds", "0.04", "--repeats", "1",
                      "--estimator", "complementary", "--out", "r.jsonl"], env, tmp_path)
    assert "bare physics [steps/s]" in rollout.stdout and "1 (CPU MuJoCo) complementary" in rollout.stdout
    assert "sync CPU dispatch" in rollout.stdout
    rows = [json.loads(line) for line in (tmp_path / "r.jsonl").read_text().splitlines()]
    assert [(r.get("simulator", "mjx"), r["estimator"], r["dispatch"]) for r in rows] == [
        ("mjx", "complementary", "sync"), ("cpu-mujoco", "complementary", "sync")]
    assert all(r["real_time_factor"] > 0 and r["physics_steps_per_s"] > r["closed_loop_steps_per_s"] for r in rows)
    robust = jaxmpc(["bench", "robustness", "--disturbance", "lateral_push=0,1", "--disturbance", "sensor_noise=1",
                     "--estimator", "complementary", "--seeds", "1", "--duration", "0.4", "--t-start", "0.1",
                     "--t-ramp", "0.2", "--push-window", "0.2,0.2", "--chunk", "2", "--out", "rb", "--no-progress"],
                    env, tmp_path)
    assert "| lateral_push" in robust.stdout and "| sensor_noise" in robust.stdout
    assert (tmp_path / "rb" / "survival.png").exists()


def test_view_of_a_missing_file_says_so(env, tmp_path):
    proc = jaxmpc(["view", "missing.rrd"], env, tmp_path, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "jaxmpc view: error: recording 'missing.rrd' does not exist"


def test_help_answers_without_noise(env, tmp_path):
    for args in (["--help"], ["walk", "--help"], ["bench", "qp", "--help"]):
        proc = jaxmpc(args, env, tmp_path)
        assert proc.stderr == "" and "usage: jaxmpc" in proc.stdout


def test_the_readme_library_example_runs(env, tmp_path):
    """The ``python`` block of the README's "Using the library", as a user pastes it."""
    text = open(os.path.join(ROOT, "README.md")).read()
    code = text.split("## Using the library", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=1500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "(4, 25, 19) [False False False False]"
