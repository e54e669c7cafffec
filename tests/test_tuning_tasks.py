"""sims.tuning_tasks, the gradient estimator of sims.tuning, sims.evolution and ``jaxmpc tune --task``.

The closed loop is compiled once in this process: the estimator's per-window
gradient program (``tuning.window_gradients``) on two robots for 0.5 s of the
``push_recovery`` task scaled to that length, in float64, every closed-loop
assertion here evaluated through it. The MPC's QP is solved to eps 1e-8, as
in test_tuning.py, so that its implicit derivative is that of what the loop
computes. ``jaxmpc tune --task`` runs once as a subprocess at the same size
in float32 (its default): its gradient and held-out programs.
"""

import argparse
import dataclasses
import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import centroidal
from jaxmpc.cli import tune as tune_cli
from jaxmpc.params import default_params, later_state_weights
from sims import catalog, evolution, tuning, tuning_tasks

K = "footsteps.k_feedback"
TASK = "push_recovery"
DURATION, WINDOW, N_ROBOTS = 0.5, 5, 2
MPC_EPS = 1e-8


@pytest.fixture(scope="module")
def params():
    return default_params(jnp.float64)


@pytest.fixture(scope="module")
def task():
    return tuning_tasks.get_task(TASK).with_duration(DURATION)


@pytest.fixture(scope="module")
def setup(params):
    return tuning.make_setup(params)


# ---------------------------------------------------------------- tasks (no simulation)


def test_the_catalog_names_the_tasks():
    assert tuple(tuning_tasks.TASKS) == tuple(catalog.TUNING_TASKS)
    for name, t in tuning_tasks.TASKS.items():
        assert t.name == name
        t.check()
    with pytest.raises(ValueError, match="unknown tuning task 'nope'.*push_recovery"):
        tuning_tasks.get_task("nope")


def test_the_task_controller_starts_from_its_mpc_weights(params):
    task = tuning_tasks.get_task(TASK)
    assert task.mpc_weights == "later"
    controller = task.controller(params)
    np.testing.assert_array_equal(controller.mpc.state_weights, later_state_weights())
    assert controller.mpc.state_weights.dtype == params.mpc.state_weights.dtype
    assert float(controller.footsteps.k_feedback) == float(params.footsteps.k_feedback)
    seed = dataclasses.replace(task, mpc_weights="seed").controller(params)
    np.testing.assert_array_equal(seed.mpc.state_weights, params.mpc.state_weights)


def test_fill_gives_a_command_line_the_task_defaults_it_left_unset():
    import argparse

    task = tuning_tasks.get_task(TASK)
    args = argparse.Namespace(clip=None, resample=False, mpc_weights=None, robots=None, seed=7)
    assert task.fill(args, "clip", "resample", "mpc_weights", robots="train_robots", seed="train_seed") is args
    assert (args.clip, args.resample, args.mpc_weights) == (task.clip, False, task.mpc_weights)
    assert (args.robots, args.seed) == (task.train_robots, 7)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(speed=(1.0, 0.5)), "speed must be a finite"),
        (dict(push=(0.0, float("nan"))), "push must be a finite"),
        (dict(rise=0.0), "rise must be positive"),
        (dict(turn_on=(0.3, 0.4)), "in order"),
        (dict(turn_length=(0.4, 2.0)), "in order"),
        (dict(push_window=(0.5, 2.95)), "end within the rollout"),
        (dict(friction=(0.0, 1.0)), "friction must be positive"),
        (dict(mpc_weights="stiff"), "unknown MPC state weights 'stiff'; choose one of seed, later"),
        (dict(gradient="second"), "task 'push_recovery': unknown estimator kind 'second'; choose one of first, zeroth, mixed"),
    ],
)
def test_a_bad_task_is_refused(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(tuning_tasks.get_task(TASK), **change).check()


def test_with_duration_scales_every_time_of_the_scenarios():
    full = tuning_tasks.get_task(TASK)
    half = full.with_duration(full.duration / 2)
    assert half.duration == full.duration / 2 and half.rise == full.rise / 2
    for name in ("first_step", "turn_on", "turn_length", "push_window"):
        np.testing.assert_allclose(getattr(half, name), np.asarray(getattr(full, name)) / 2)
    assert (half.speed, half.push, half.window, half.fall_cost) == (full.speed, full.push, full.window, full.fall_cost)
    half.check()
    with pytest.raises(ValueError, match="positive"):
        full.with_duration(0.0)


def test_scenario_batch_draws_each_robot_from_its_own_generator(task, setup, params):
    leaves = tuning.parse_leaves(K, params)
    six = tuning_tasks.scenario_batch(task, setup, 7, 6, leaves, params, jnp.float64)
    again = tuning_tasks.scenario_batch(task, setup, 7, 6, leaves, params, jnp.float64)
    tail = tuning_tasks.scenario_batch(task, setup, 7, 4, leaves, params, jnp.float64, first=2)
    other = tuning_tasks.scenario_batch(task, setup, 8, 6, leaves, params, jnp.float64)
    for name in ("push_impulse", "push_time", "push_direction", "friction", "payload"):
        a = np.asarray(getattr(six.disturbance, name))
        np.testing.assert_array_equal(a, getattr(again.disturbance, name))
        np.testing.assert_array_equal(a[2:], getattr(tail.disturbance, name))
        assert not np.array_equal(a, getattr(other.disturbance, name))
    np.testing.assert_array_equal(np.asarray(six.profiles.values)[2:], tail.profiles.values)
    d = six.disturbance
    assert np.all((np.asarray(d.push_impulse) >= 1.0) & (np.asarray(d.push_impulse) <= 3.0))
    np.testing.assert_allclose(np.abs(np.asarray(d.push_direction)), np.pi / 2)
    t0, t1 = task.push_window
    assert np.all((np.asarray(d.push_time) >= t0) & (np.asarray(d.push_time) <= t1))
    assert np.all((np.asarray(d.friction) >= 0.5) & (np.asarray(d.friction) <= 1.0))
    assert np.all((np.asarray(d.payload) >= 0.0) & (np.asarray(d.payload) <= 0.5))
    np.testing.assert_array_equal(six.base_velocity, 0.0)
    eps = np.asarray(six.noise[K])
    np.testing.assert_array_equal(eps[:3], -eps[3:])


def test_the_commands_rest_step_turn_and_stop_turning(task, setup, params):
    from jaxmpc import joystick

    batch = tuning_tasks.scenario_batch(task, setup, 0, 4, tuning.parse_leaves(K, params), params, jnp.float64)
    times, values = np.asarray(batch.profiles.times), np.asarray(batch.profiles.values)
    for b in range(4):
        profile = joystick.Profile(times=jnp.asarray(times[b]), values=jnp.asarray(values[b]))
        first, on, off = times[b, 1], times[b, 3], times[b, 5]
        at = lambda t: np.asarray(joystick.command(profile, t))  # noqa: E731
        np.testing.assert_array_equal(at(0.0), 0.0)
        vx, vy, wz = values[b, 4]
        assert task.speed[0] <= vx <= task.speed[1] and task.lateral[0] <= vy <= task.lateral[1]
        assert task.turn[0] <= abs(wz) <= task.turn[1]
        np.testing.assert_allclose(at(first + task.rise), [vx, vy, 0.0])
        np.testing.assert_allclose(at(on + task.rise + 1e-9), [vx, vy, wz], atol=1e-6)
        np.testing.assert_allclose(at(off + task.rise), [vx, vy, 0.0])
        assert task.first_step[0] <= first <= task.first_step[1] and task.turn_on[0] <= on <= task.turn_on[1]
        assert task.turn_length[0] <= off - on <= task.turn_length[1] and off + task.rise <= task.duration


def test_scenario_batch_refuses_bad_batches(task, setup, params):
    leaves = tuning.parse_leaves(K, params)
    with pytest.raises(ValueError, match="even"):
        tuning_tasks.scenario_batch(task, setup, 0, 3, leaves, params)
    with pytest.raises(ValueError, match="non-negative integers"):
        tuning_tasks.scenario_batch(task, setup, -1, 2, leaves, params)


# ---------------------------------------------------------------- the estimator's arithmetic (no simulation)


def test_combine_drops_non_finite_windows_clips_and_averages():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((4, 3))
    b = rng.standard_normal((4, 3, 2))
    a[1, 2] = np.nan
    b[3, 0, 1] = np.inf
    clip = 1.5
    g, info = tuning.combine({"a": jnp.asarray(a), "b": jnp.asarray(b)}, clip)
    finite = np.isfinite(a) & np.all(np.isfinite(b), axis=-1)
    norms = np.sqrt(np.where(finite, a, 0) ** 2 + np.sum(np.where(finite[..., None], b, 0) ** 2, axis=-1))
    with np.errstate(divide="ignore"):
        scale = np.where(finite, np.minimum(1.0, clip / norms), 0.0)
    robot_a = np.sum(scale * np.where(finite, a, 0), axis=1)
    robot_b = np.sum(scale[..., None] * np.where(finite[..., None], b, 0), axis=1)
    np.testing.assert_allclose(g["a"], robot_a.mean(), rtol=1e-14)
    np.testing.assert_allclose(g["b"], robot_b.mean(axis=0), rtol=1e-14)
    np.testing.assert_allclose(info["robot_grads"]["b"], robot_b, rtol=1e-14)
    np.testing.assert_array_equal(info["nonfinite"], (~finite).sum(axis=1))
    np.testing.assert_array_equal(info["clipped"], (finite & (norms > clip)).sum(axis=1))
    unclipped, _ = tuning.combine({"a": jnp.asarray(a), "b": jnp.asarray(b)}, float("inf"))
    np.testing.assert_allclose(unclipped["a"], np.sum(np.where(finite, a, 0), axis=1).mean(), rtol=1e-14)


def test_a_paired_batch_runs_each_scenario_at_both_draws_of_its_pair(task, setup, params):
    leaves = tuning.parse_leaves(K, params)
    paired = tuning_tasks.scenario_batch(task, setup, 7, 6, leaves, params, jnp.float64, paired=True)
    plain = tuning_tasks.scenario_batch(task, setup, 7, 6, leaves, params, jnp.float64)
    assert paired.paired and not plain.paired
    for name in ("push_impulse", "push_time", "push_direction", "friction", "payload"):
        a = np.asarray(getattr(paired.disturbance, name))
        np.testing.assert_array_equal(a[:3], a[3:])
        np.testing.assert_array_equal(a[:3], np.asarray(getattr(plain.disturbance, name))[:3])
    values = np.asarray(paired.profiles.values)
    np.testing.assert_array_equal(values[:3], values[3:])
    eps = np.asarray(paired.noise[K])
    np.testing.assert_array_equal(eps[:3], -eps[3:])


def _paired_objective(task, setup, params, n_robots=8, sigma=0.01):
    return tuning_tasks.objective(task, params, tuning.parse_leaves(f"{K},log:swing.apex_height", params),
                                  seed=task.train_seed, n_robots=n_robots, setup=setup, smoothing={K: sigma},
                                  paired=True)


def test_zeroth_order_of_a_quadratic_is_its_pairs_central_differences(task, setup, params):
    """``J_b = a k_b^2`` at ``k_b = k +- sigma eps_b``: each pair's estimate is ``2 a k eps_b^2`` exactly; the
    leaf without smoothing gets 0; an unpaired batch is refused."""
    objective = _paired_objective(task, setup, params)
    k, a = 0.03, 3.0
    phi = {K: jnp.asarray(k, jnp.float64), "swing.apex_height": jnp.asarray(-2.5, jnp.float64)}
    psi = tuning.coordinates(objective, phi)
    z = tuning.zeroth_order(objective, a * psi[K] ** 2)
    eps = np.asarray(objective.batch.noise[K])[:4]
    np.testing.assert_allclose(z[K], 2 * a * k * eps**2, rtol=1e-10)
    np.testing.assert_array_equal(z["swing.apex_height"], 0.0)
    unpaired = objective.replace(batch=objective.batch.replace(paired=False))
    with pytest.raises(ValueError, match="paired batch"):
        tuning.zeroth_order(unpaired, a * psi[K] ** 2)
    for kind in ("zeroth", "mixed"):
        with pytest.raises(ValueError, match="paired batch"):
            tuning.estimate(unpaired, phi, tuning.Estimator(kind=kind), lambda o, p: None)
    with pytest.raises(ValueError, match="unknown estimator kind"):
        tuning.estimate(objective, phi, tuning.Estimator(kind="second"))
    with pytest.raises(ValueError, match="bias_z must be positive"):
        tuning.estimate(objective, phi, tuning.Estimator(kind="mixed", bias_z=0.0))


def test_mix_weights_by_inverse_variance_and_drops_a_biased_pathwise_estimate():
    rng = np.random.default_rng(1)
    f = rng.normal(1.0, 0.1, size=(16, 2))
    z = rng.normal(1.0, 1.0, size=(8, 2))
    z[:, 1] = 0.0
    g, info = tuning.mix({"x": jnp.asarray(f)}, {"x": jnp.asarray(z)}, 2.0)
    s_f, s_z = f.var(axis=0, ddof=1) / 16, z.var(axis=0, ddof=1) / 8
    a = s_z[0] / (s_f[0] + s_z[0])
    assert abs(f[:, 0].mean() - z[:, 0].mean()) < 2 * np.sqrt(s_f[0] + s_z[0])
    np.testing.assert_allclose(info["first_weight"]["x"], [a, 1.0], rtol=1e-12)
    np.testing.assert_allclose(g["x"], [a * f[:, 0].mean() + (1 - a) * z[:, 0].mean(), f[:, 1].mean()], rtol=1e-12)
    np.testing.assert_array_equal(info["biased"]["x"], [False, False])
    far = f + 5.0
    g, info = tuning.mix({"x": jnp.asarray(far)}, {"x": jnp.asarray(z)}, 2.0)
    np.testing.assert_allclose(g["x"], [z[:, 0].mean(), far[:, 1].mean()], rtol=1e-12)
    np.testing.assert_array_equal(info["biased"]["x"], [True, False])


def test_estimate_of_each_kind_on_a_quadratic(task, setup, params):
    """:func:`tuning.estimate` with a stand-in for the rollouts (``J_b = a k_b^2``, its exact pathwise
    gradient ``2 a k_b``): the first-order kind averages the robots, the zeroth-order one the pairs, the
    mixed one is :func:`tuning.mix` of the two."""
    objective = _paired_objective(task, setup, params)
    a = 3.0

    def scores(psi):
        return a * psi[K] ** 2 + 0.0 * psi["swing.apex_height"]

    def gradients(obj, psi):
        value = scores({p: x[:, 0] for p, x in psi.items()})
        return (value, {"score": value}), {K: 2 * a * psi[K], "swing.apex_height": jnp.zeros_like(psi[K])}

    phi = {K: jnp.asarray(0.05, jnp.float64), "swing.apex_height": jnp.asarray(-2.5, jnp.float64)}
    psi = tuning.coordinates(objective, phi)
    (_, _), first = tuning.estimate(objective, phi, tuning.Estimator(), gradients)
    np.testing.assert_allclose(first[K], np.mean(2 * a * psi[K]), rtol=1e-12)
    (_, aux), zeroth = tuning.estimate(objective, phi, tuning.Estimator(kind="zeroth"),
                                       lambda obj, psi: (scores(psi), {"score": scores(psi)}))
    np.testing.assert_allclose(zeroth[K], np.mean(aux["zeroth_grads"][K]), rtol=1e-12)
    (_, aux), mixed = tuning.estimate(objective, phi, tuning.Estimator(kind="mixed"), gradients)
    expected, _ = tuning.mix(aux["robot_grads"], aux["zeroth_grads"], 2.0)
    np.testing.assert_allclose(mixed[K], expected[K], rtol=1e-12)
    assert not bool(aux["biased"][K])


def test_estimate_points_runs_the_points_side_by_side_on_copies_of_the_batch(task, setup, params):
    """:func:`tuning.estimate_points` calls the rollouts once, on a batch holding a copy of the robots for
    each point, and each point's estimate of every kind is :func:`tuning.estimate`'s of it alone."""
    objective = _paired_objective(task, setup, params)
    a = 3.0
    calls = []

    def gradients(obj, psi):
        calls.append(obj.n_robots)
        value = a * psi[K][:, 0] ** 2
        return (value, {"score": value}), {K: 2 * a * psi[K], "swing.apex_height": jnp.zeros_like(psi[K])}

    def scores(obj, psi):
        calls.append(obj.n_robots)
        return a * psi[K] ** 2, {"score": a * psi[K] ** 2}

    phis = [{K: jnp.asarray(k, jnp.float64), "swing.apex_height": jnp.asarray(-2.5, jnp.float64)}
            for k in (0.05, -0.02, 0.1)]
    wide = tuning.tiled(objective, 3)
    assert wide.n_robots == 24 and tuning.tiled(objective, 1) is objective
    np.testing.assert_array_equal(wide.batch.disturbance.push_time[16:], objective.batch.disturbance.push_time)
    np.testing.assert_array_equal(wide.batch.noise[K][8:16], objective.batch.noise[K])
    for kind, program in (("first", gradients), ("zeroth", scores), ("mixed", gradients)):
        estimator = tuning.Estimator(kind=kind)
        calls.clear()
        together = tuning.estimate_points(objective, phis, estimator, program)
        assert calls == [24]
        for phi, ((value, aux), g) in zip(phis, together):
            (value1, aux1), g1 = tuning.estimate(objective, phi, estimator, program)
            assert float(value) == pytest.approx(float(value1), rel=1e-12)
            np.testing.assert_allclose(g[K], g1[K], rtol=1e-12)
            np.testing.assert_allclose(aux["score"], aux1["score"], rtol=1e-12)
    with pytest.raises(ValueError, match="at least one point"):
        tuning.estimate_points(objective, [], tuning.Estimator(), gradients)
    with pytest.raises(ValueError, match="copies must be at least 1"):
        tuning.tiled(objective, 0)


def test_weights_and_windows_are_checked(task, setup, params):
    with pytest.raises(ValueError, match="non-negative"):
        tuning.make_weights(fall_cost=-1.0)
    with pytest.raises(ValueError, match="non-negative"):
        tuning.make_weights(tilt_weight=-1.0)
    objective = tuning_tasks.objective(task, params, tuning.parse_leaves(K, params), seed=0, n_robots=2, setup=setup)
    assert objective.n_robots == 2 and objective.n_mpc_steps == 25
    assert objective.robot_seconds == pytest.approx(2 * DURATION)
    phi = {K: jnp.asarray(0.03)}
    for window in (-1, 7):
        with pytest.raises(ValueError, match="must divide the rollout's 25 MPC steps"):
            tuning.window_points(objective, phi, window)
    assert tuning.window_points(objective, phi, 5)[K].shape == (2, 5)
    assert tuning.window_points(objective, phi, 0)[K].shape == (2, 1)


# ---------------------------------------------------------------- evolution strategies (no simulation)


def _bowl(objective, phis):
    """A batched stand-in for tuning.sweep: J = sum (x - 1)^2 + 10 (y + 0.5)^2 per point."""
    j = jnp.sum((phis["x"] - 1.0) ** 2, axis=-1) + 10.0 * (phis["y"] + 0.5) ** 2
    return j, dict(fallen=jnp.zeros(j.shape + (2,), bool), score=j[:, None])


@pytest.mark.parametrize("strategy", evolution.STRATEGIES)
def test_an_evolution_strategy_finds_the_minimum_of_a_bowl(strategy):
    class Stub:
        robot_seconds = 3.0

    phi0 = {"x": jnp.zeros(3), "y": jnp.asarray(0.0)}
    generations = 60 if strategy == "cma_es" else 150
    phi, history = evolution.evolve(_bowl, Stub(), phi0, strategy, population=8, generations=generations, sigma=0.3,
                                    lr=0.05, scales={"y": 0.5}, chunk=3, progress=False)
    assert len(history) == generations and history[-1]["robot_seconds"] == generations * 8 * 3.0
    np.testing.assert_allclose(phi["x"], 1.0, atol=0.05)
    np.testing.assert_allclose(phi["y"], -0.5, atol=0.05)
    start, end = (float(_bowl(None, tuning.stacked([p]))[0][0]) for p in (phi0, phi))
    assert end < 0.01 * start
    assert history[0]["mean"] == {"x": [0.0, 0.0, 0.0], "y": 0.0}


def test_evolve_scores_generation_g_on_the_objective_it_is_given_for_g():
    class Stub:
        def __init__(self, g):
            self.g, self.robot_seconds = g, 2.0 + g

    seen = []

    def sweep_fn(objective, phis):
        seen.append(objective.g)
        return _bowl(objective, phis)

    phi0 = {"x": jnp.zeros(3), "y": jnp.asarray(0.0)}
    _, history = evolution.evolve(sweep_fn, Stub, phi0, "cma_es", population=4, generations=3, sigma=0.3, chunk=2,
                                  progress=False)
    assert seen == [0, 0, 1, 1, 2, 2]
    assert [e["robot_seconds"] for e in history] == [4 * 2.0, 4 * 2.0 + 4 * 3.0, 4 * 2.0 + 4 * 3.0 + 4 * 4.0]


def test_evolve_refuses_bad_settings():
    phi0 = {"x": jnp.zeros(2)}
    with pytest.raises(ValueError, match="unknown strategy"):
        evolution.make_strategy("ga", phi0, 4, 0.1)
    with pytest.raises(ValueError, match="even for open_es"):
        evolution.make_strategy("open_es", phi0, 5, 0.1)
    with pytest.raises(ValueError, match="sigma must be positive"):
        evolution.make_strategy("cma_es", phi0, 4, 0.0)
    with pytest.raises(ValueError, match="generations"):
        evolution.evolve(_bowl, None, phi0, generations=0)


# ---------------------------------------------------------------- command-line options (no simulation)


def _args(argv):
    parser = argparse.ArgumentParser()
    tune_cli.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--task", TASK, "--vx", "0,1"], "--vx does not apply with --task"),
        (["--task", TASK, "--friction", "0.5"], "--friction does not apply with --task"),
        (["--held-out", "4"], "--held-out applies only with --task"),
        (["--resample"], "--resample applies only with --task"),
    ],
)
def test_task_options_are_checked_before_anything_runs(argv, message):
    with pytest.raises(ValueError, match=message):
        tune_cli.check(_args(argv))


def test_resample_draws_the_next_robots_of_the_training_seed_at_each_evaluation(params):
    args = _args(["--task", TASK, "--duration", str(DURATION), "--robots", "2", "--held-out", "0", "--resample"])
    tune_cli.check(args)
    leaves = tuning.parse_leaves(K, params)
    objective, held_out, _, objective_at = tune_cli._objectives(args, params, leaves)
    assert held_out is None
    same, other = objective_at(0), objective_at(1)
    assert jax.tree_util.tree_structure(other) == jax.tree_util.tree_structure(objective)
    for a, b, c in zip(*(jax.tree_util.tree_leaves(o.batch) for o in (objective, same, other))):
        np.testing.assert_array_equal(a, b)
        assert a.shape == c.shape
    task = tuning_tasks.get_task(TASK).with_duration(DURATION)
    expected = tuning_tasks.scenario_batch(task, objective.setup, task.train_seed, 2, leaves, params, jnp.float64,
                                           first=2, paired=task.gradient != "first")
    for a, b in zip(jax.tree_util.tree_leaves(other.batch), jax.tree_util.tree_leaves(expected)):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, c) for a, c in zip(jax.tree_util.tree_leaves(objective.batch),
                                                        jax.tree_util.tree_leaves(other.batch)))
    args = _args(["--task", TASK, "--robots", "2", "--no-resample"])
    tune_cli.check(args)
    assert tune_cli._objectives(args, params, leaves)[3] is None


def test_a_task_fills_the_estimator_and_batch_options_left_out(params):
    task = tuning_tasks.get_task(TASK)
    assert task.clip == 1.0 and task.resample
    leaves = tuning.parse_leaves(K, params)
    args = _args(["--task", TASK, "--duration", str(DURATION), "--robots", "2", "--held-out", "0"])
    tune_cli.check(args)
    _, _, estimator, objective_at = tune_cli._objectives(args, params, leaves)
    assert (args.clip, args.resample, float(estimator.clip)) == (task.clip, True, task.clip)
    assert args.gradient == estimator.kind == task.gradient == "mixed"
    assert objective_at is not None
    args = _args(["--task", TASK, "--duration", str(DURATION), "--robots", "2", "--held-out", "0", "--clip", "3",
                  "--no-resample"])
    tune_cli.check(args)
    _, _, estimator, objective_at = tune_cli._objectives(args, params, leaves)
    assert (args.clip, args.resample, float(estimator.clip), objective_at) == (3.0, False, 3.0, None)
    args = _args(["--task", TASK, "--duration", str(DURATION), "--robots", "2", "--held-out", "0", "--clip", "inf"])
    tune_cli.check(args)
    assert float(tune_cli._objectives(args, params, leaves)[2].clip) == float("inf")


def test_the_summary_names_each_gradient_estimator():
    lines = {kind: tune_cli._describe(tuning.Estimator(window=WINDOW, clip=5.0, kind=kind))
             for kind in catalog.GRADIENT_ESTIMATORS}
    assert lines["first"] == f"estimator: pathwise, windows of {WINDOW} MPC steps, clip 5"
    assert lines["mixed"] == (f"estimator: mixed, pathwise (windows of {WINDOW} MPC steps, clip 5) and zeroth-order "
                              "by inverse variance")
    assert lines["zeroth"].startswith("estimator: zeroth-order")


def test_without_a_task_the_options_keep_their_defaults():
    args = _args([])
    tune_cli.check(args)
    for name, default in tune_cli.OBJECTIVE_DEFAULTS.items():
        assert getattr(args, name) == default
    assert args.seed == 0 and args.task is None and args.window is None and args.held_out is None
    with pytest.raises(SystemExit):
        _args(["--task", "nope"])


@pytest.mark.parametrize("argv", [["--held-out", "3"], ["--robots", "3"], ["--robots", "0"]])
def test_batch_sizes_are_refused_unless_even(argv, capsys):
    with pytest.raises(SystemExit):
        _args(["--task", TASK, *argv])
    assert f"argument {argv[0]}: must be an even integer" in capsys.readouterr().err


# ---------------------------------------------------------------- the closed loop (one compiled gradient program)


@pytest.fixture(scope="module")
def converged_mpc():
    """The MPC solved to eps 1e-8 while this module traces and runs (see test_tuning.converged_mpc)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(centroidal, "solve", functools.partial(centroidal.solve, eps_abs=MPC_EPS, eps_rel=MPC_EPS))
        yield


@pytest.fixture(scope="module")
def train(task, params, converged_mpc):
    return tuning_tasks.objective(task, params, tuning.parse_leaves(K, params), seed=task.train_seed,
                                  n_robots=N_ROBOTS)


@pytest.fixture(scope="module")
def program():
    """The estimator's per-window gradients on the training batch, jitted (compiled at its first call)."""
    return jax.jit(functools.partial(tuning.window_gradients, window=WINDOW, truncate=True))


def _estimate(objective, program, k):
    return tuning.estimate(objective, {K: jnp.asarray(k, jnp.float64)}, tuning.Estimator(window=WINDOW), program)


@pytest.fixture(scope="module")
def at_start(train, program):
    """``((J, aux), g)`` of the estimator at k = 0.03, the seed's value."""
    return _estimate(train, program, 0.03)


def test_the_estimators_gradient_is_finite_and_the_robots_mean(at_start):
    (value, aux), g = at_start
    assert np.isfinite(float(value)) and np.isfinite(float(g[K])) and jnp.asarray(g[K]).dtype == jnp.float64
    assert float(value) == pytest.approx(float(np.mean(aux["score"])), rel=1e-12)
    assert float(g[K]) == pytest.approx(float(np.mean(aux["robot_grads"][K])), rel=1e-12)
    norms = np.asarray(aux["window_norms"])
    assert norms.shape == (N_ROBOTS, 25 // WINDOW) and np.all(np.isfinite(norms)), norms
    assert int(np.sum(aux["nonfinite"])) == 0 and int(np.sum(aux["clipped"])) == 0
    assert not np.any(aux["fallen"]) and int(np.sum(aux["qp_failures"])) == 0


def test_the_last_windows_gradient_is_the_derivative_of_the_score(train, program):
    """In the last window the truncated gradient is exact: robot b's score against its last window's copy of
    k, by central differences through the same program (robots are independent: one pair of evaluations
    perturbs every robot's copy)."""
    psi = tuning.window_points(train, {K: jnp.asarray(0.03, jnp.float64)}, WINDOW)
    (_, _), grads = program(train, psi)
    h = 1e-5
    scores = [np.asarray(program(train, {K: psi[K].at[:, -1].add(s * h)})[0][0]) for s in (1, -1)]
    fd = (scores[0] - scores[1]) / (2 * h)
    grad = np.asarray(grads[K])[:, -1]
    assert np.all(np.abs(fd) > 0), fd
    np.testing.assert_allclose(grad, fd, rtol=0.1)


def test_the_zeroth_order_and_mixed_estimates_through_the_closed_loop(task, params, setup, train, program):
    """A paired batch of the training batch's sizes through the same compiled program (the batch's
    ``paired`` flag is static, so it is cleared for the call): finite float64 estimates, the pair's
    central difference along its draw, and the mix of the two estimates (one pair: no spread, so the
    zeroth-order one alone)."""
    paired = tuning_tasks.objective(task, params, tuning.parse_leaves(K, params), seed=task.train_seed,
                                    n_robots=N_ROBOTS, paired=True)
    unflagged = paired.replace(batch=paired.batch.replace(paired=False))
    phi = {K: jnp.asarray(0.03, jnp.float64)}
    (scores, _), grads = program(unflagged, tuning.window_points(unflagged, phi, WINDOW))
    z = tuning.zeroth_order(paired, scores)
    scores = np.asarray(scores)
    sigma = float(paired.smoothing[K])
    assert sigma > 0 and np.all(np.isfinite(scores)) and scores[0] != scores[1]
    eps = float(paired.batch.noise[K][0])
    np.testing.assert_allclose(z[K], [(scores[0] - scores[1]) / 2 * eps / sigma], rtol=1e-12)
    _, info = tuning.combine(grads, float("inf"))
    assert np.all(np.isfinite(info["robot_grads"][K]))
    g, mixed = tuning.mix(info["robot_grads"], z, 2.0)
    assert float(mixed["first_weight"][K]) == 0.0 and float(g[K]) == pytest.approx(float(z[K][0]), rel=1e-12)


# ---------------------------------------------------------------- the command line (a subprocess, float32)


def test_jaxmpc_tune_task_tunes_on_the_training_batch_and_reports_the_held_out_one(tmp_path):
    """The task's mixed estimator at its clip and weights, resampling its (paired) training batch; a rerun
    into the folder with another window is refused. (The pathwise estimator alone runs the same program:
    test_the_estimators_gradient_is_finite_and_the_robots_mean; a second subprocess run cost CI 1.5-3
    minutes of compilation.)"""
    from test_commands import jaxmpc

    env = dict(os.environ, JAXMPC_CACHE="off", PYTHONUNBUFFERED="1")
    out = tmp_path / "tune"
    argv = ["tune", "--task", TASK, "--duration", str(DURATION), "--robots", str(N_ROBOTS), "--held-out", "2",
            "--window", str(WINDOW), "--steps", "1", "--sweep", "2", "--sweep-range=0,0.1", "--no-progress",
            "--out", str(out)]
    proc = jaxmpc(argv, env, tmp_path)
    assert "Traceback" not in proc.stderr
    figures = json.loads((out / "tune.json").read_text())
    assert figures["task"] == TASK and figures["dtype"] == "float32" and figures["mpc_weights"] == "later"
    assert any(line.split() == ["MPC", "state", "weights", "later"] for line in proc.stdout.splitlines()), proc.stdout
    assert figures["estimator"] == dict(window=WINDOW, clip=1.0, kind="mixed") and figures["resample"]
    assert "estimator: mixed" in proc.stdout, proc.stdout
    assert "a fresh training batch at every evaluation" in proc.stdout, proc.stdout
    grads = [e["grad"][K] for e in figures["history"]]
    assert len(grads) == 2 and np.all(np.isfinite(grads))
    assert [e["nonfinite_windows"] for e in figures["history"]] == [0, 0]
    held = figures["held_out"]
    assert held["robots"] == 2 and np.isfinite(held["initial"]["loss"]) and np.isfinite(held["final"]["loss"])
    assert held["initial"]["loss"] != figures["initial"]["loss"]
    assert figures["sweep"]["held_out"] and len(figures["sweep"]["loss"]) == 2
    assert figures["robot_seconds"] == dict(tuning=2 * N_ROBOTS * DURATION, sweep=2 * 2 * DURATION)
    lines = proc.stdout.splitlines()
    assert any(line.startswith("objective (held-out)") for line in lines), proc.stdout
    assert any(line.split()[:2] == ["simulated", "robot-seconds"] for line in lines), proc.stdout
    for name in ("history.csv", "held_out.csv", "sweep.csv"):
        assert (out / name).stat().st_size > 0
    assert (out / "tune.png").read_bytes()[:4] == b"\x89PNG"
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["step", "loss", "grad_norm", "fallen", "seconds", "nonfinite_windows", "clipped_windows"]
    other = list(argv)
    other[other.index("--window") + 1] = "25"
    proc = jaxmpc(other, env, tmp_path, check=False)
    assert proc.returncode == 2 and "window" in proc.stderr and "differ" in proc.stderr, proc.stderr


def test_log_weights_of_the_later_set_are_refused_with_the_way_out(tmp_path):
    from test_commands import jaxmpc

    env = dict(os.environ, JAXMPC_CACHE="off")
    proc = jaxmpc(["tune", "--task", TASK, "--leaves", f"{K},log:mpc.state_weights", "--steps", "0"], env, tmp_path,
                  check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "log:mpc.state_weights needs a positive value" in proc.stderr and "--mpc-weights seed" in proc.stderr


def test_jaxmpc_tune_task_with_the_zeroth_order_estimator(tmp_path):
    """``--gradient zeroth`` in float32: the objective's program alone (no reverse pass), a paired training
    batch, finite estimates; ``--gradient`` without a task is refused."""
    from test_commands import jaxmpc

    env = dict(os.environ, JAXMPC_CACHE="off", PYTHONUNBUFFERED="1")
    out = tmp_path / "tune"
    argv = ["tune", "--task", TASK, "--duration", str(DURATION), "--robots", "4", "--held-out", "0",
            "--window", str(WINDOW), "--gradient", "zeroth", "--steps", "1", "--no-progress", "--out", str(out)]
    proc = jaxmpc(argv, env, tmp_path)
    assert "Traceback" not in proc.stderr
    figures = json.loads((out / "tune.json").read_text())
    assert figures["estimator"]["kind"] == "zeroth" and figures["dtype"] == "float32"
    grads = [e["grad"][K] for e in figures["history"]]
    assert len(grads) == 2 and np.all(np.isfinite(grads)) and any(g != 0 for g in grads), grads
    assert "zeroth-order" in proc.stdout + proc.stderr
    proc = jaxmpc(["tune", "--gradient", "zeroth", "--steps", "0"], env, tmp_path, check=False)
    assert proc.returncode == 2 and "--gradient applies only with --task" in proc.stderr, proc.stderr
