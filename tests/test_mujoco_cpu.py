"""One robot on CPU MuJoCo (sims.mujoco_cpu) against the batched MJX closed loop, and its benchmark row."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import gait as gaits
from jaxmpc import joystick
from jaxmpc.params import default_params
from sims import benchmark, closed_loop, mujoco_cpu
from sims import rollout as ro

DURATION = 1.0


@pytest.fixture(scope="module")
def walk():
    """The same walk (ramp to 0.5 m/s) on CPU MuJoCo and on MJX, float64."""
    params = default_params(jnp.float64)
    g = gaits.library_gait("walking_trot", params.timing)
    profile = joystick.ramp((0.5, 0.0, 0.0), 0.5, 0.2)
    loop = mujoco_cpu.make_loop(params, g)
    cpu, timing = mujoco_cpu.run(loop, profile, DURATION)
    n_mpc = int(round(DURATION / params.timing.dt_mpc))
    setup = closed_loop.make_setup(params)
    _, mjx_trace = jax.jit(lambda p: closed_loop.simulate(setup, p, ro.stack(profile, 1), g, n_mpc))(params)
    return params, loop, cpu, timing, jax.tree_util.tree_map(np.asarray, mjx_trace)


def test_cpu_mujoco_follows_mjx(walk):
    """MuJoCo's C physics and MJX integrate the same model: one second of walking under the
    controller gives the same states to rounding (both float64)."""
    _, _, cpu, _, mjx_trace = walk
    cpu_leaves, cpu_tree = jax.tree_util.tree_flatten_with_path(cpu)
    mjx_leaves, mjx_tree = jax.tree_util.tree_flatten_with_path(mjx_trace)
    assert cpu_tree == mjx_tree
    for (path, a), (_, b) in zip(cpu_leaves, mjx_leaves):
        assert a.shape == b.shape, jax.tree_util.keystr(path)
    np.testing.assert_allclose(cpu.q, mjx_trace.q, atol=1e-9)
    np.testing.assert_allclose(cpu.v, mjx_trace.v, atol=1e-7)
    np.testing.assert_allclose(cpu.tau, mjx_trace.tau, atol=1e-6)
    np.testing.assert_allclose(cpu.velocity, mjx_trace.velocity, atol=1e-7)
    np.testing.assert_allclose(cpu.diagnostics.feet, mjx_trace.diagnostics.feet, atol=1e-9)
    np.testing.assert_allclose(cpu.diagnostics.forces, mjx_trace.diagnostics.forces, atol=1e-5)
    np.testing.assert_array_equal(cpu.diagnostics.mpc_status, mjx_trace.diagnostics.mpc_status)
    np.testing.assert_allclose(cpu.t, mjx_trace.t)


def test_cpu_mujoco_metrics_and_limits(walk):
    params, _, cpu, timing, mjx_trace = walk
    m = closed_loop.metrics(cpu, params.robot.height, window=(0.5, DURATION))
    ref = closed_loop.metrics(mjx_trace, params.robot.height, window=(0.5, DURATION))
    for key in ("vx_error", "height_error", "tau_peak", "energy"):
        np.testing.assert_allclose(m[key], ref[key], rtol=1e-6, atol=1e-9)
    assert not m["fallen"][0] and m["qp_failures"][0] == 0
    assert m["tau_peak"][0] <= params.wbc.torque_limit + 1e-9
    assert timing["wall_seconds"] > 0 and timing["compile_seconds"] >= 0


def test_cpu_mujoco_rejects_bad_input(walk):
    params, loop, _, _, _ = walk
    profile = joystick.constant(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="at least one MPC step"):
        mujoco_cpu.run(loop, profile, 0.001)
    with pytest.raises(ValueError, match="qvel0 must have shape"):
        mujoco_cpu.run(loop, profile, 0.02, qvel0=np.zeros(3))
    batched = gaits.gait_library(params.timing)
    with pytest.raises(ValueError, match="one robot"):
        mujoco_cpu.make_loop(params, batched)


def test_walk_on_cpu_mujoco(capsys):
    from jaxmpc import cli

    assert cli.main(["walk", "--simulator", "mujoco", "--robots", "1", "--duration", "0.2", "--plot", "",
                     "--no-progress"]) == 0
    out = capsys.readouterr().out
    rows = {" ".join(line.split()[:-1]): line.split()[-1] for line in out.splitlines()[1:]}
    assert rows["falls"] == "0" and float(rows["real-time factor"]) > 0
    assert cli.main(["walk", "--simulator", "mujoco", "--robots", "2", "--duration", "0.2", "--plot", ""]) == 2
    assert "jaxmpc walk: error: --simulator mujoco runs one robot" in capsys.readouterr().err


def test_benchmark_cpu_mujoco_row():
    row = benchmark.measure_cpu_mujoco(0.04, jnp.float32, "complementary")
    assert row["simulator"] == "cpu-mujoco" and row["batch"] == 1 and row["estimator"] == "complementary"
    assert row["closed_loop_steps_per_s"] > 0 and row["physics_steps_per_s"] > row["closed_loop_steps_per_s"]
    assert row["real_time_factor"] == pytest.approx(row["closed_loop_steps_per_s"] * 1e-3)


def test_benchmark_rejects_bad_sizes(capsys):
    from jaxmpc import cli

    with pytest.raises(SystemExit):
        cli.main(["bench", "rollout", "--batch", "0"])
    assert "jaxmpc bench rollout: error: argument --batch: must be a positive integer" in capsys.readouterr().err


def test_steps_the_fast_path_leaves_unsolved_are_redone_with_the_fallback(walk, monkeypatch):
    """With no active-set round allowed, every step's fast path leaves the whole-body QP
    unsolved: the loop redoes each with the ADMM fallback (compiled on first need, its time
    counted as compilation) and walks as the fast path did."""
    from jaxmpc import wbc

    params, _, cpu, _, _ = walk
    monkeypatch.setattr(wbc, "WARM_ROUNDS", 0)
    loop = mujoco_cpu.make_loop(params, gaits.library_gait("walking_trot", params.timing))
    profile = joystick.ramp((0.5, 0.0, 0.0), 0.5, 0.2)
    redone, timing = mujoco_cpu.run(loop, profile, 0.1)
    steps = redone.steps
    np.testing.assert_allclose(redone.q[0], cpu.q[0, :steps], atol=1e-9)
    np.testing.assert_allclose(redone.tau[0], cpu.tau[0, :steps], atol=1e-6)
    assert timing["compile_seconds"] > 0 and redone.safety_steps.sum() == 0


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_packing_carries_every_dtype_bit_for_bit(dtype):
    tree = dict(count=jnp.asarray([-5, 7, 2**31 - 1], jnp.int32), flags=jnp.asarray([True, False, True]),
                x=jnp.asarray([[np.pi, -0.0], [np.nextafter(1.0, 2.0), 1e-30]], dtype), nan=jnp.asarray(np.nan, dtype))
    tau = jnp.asarray(np.linspace(-2.7, 2.7, 12), dtype)
    packing = mujoco_cpu._Packing.of(tree, tau)
    words = jax.jit(lambda t: packing.pack(t, tau, True))(tree)
    assert words.dtype == jnp.uint32 and words.ndim == 1
    tau_back, retry = packing.header(words)
    assert retry is True and tau_back.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(tau_back.view(np.uint8), np.asarray(tau).view(np.uint8))
    for back in (jax.jit(packing.unpack)(words), packing.unpack(np.asarray(words), np)):
        for key, want in tree.items():
            got = np.asarray(back[key])
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(np.atleast_1d(got).view(np.uint8), np.atleast_1d(np.asarray(want)).view(np.uint8))
    assert packing.header(packing.pack(tree))[1] is False
