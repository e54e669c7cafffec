"""sims.sweep: sweep specs, batched parameters, the results file, and a tiny closed-loop
sweep checked against the same runs made one by one, interrupted and resumed.

Two compilations in all: the sweep's chunk (3 runs) and the one-robot reference.
"""

import argparse
import json
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from jaxmpc import gait as gaits
from jaxmpc import joystick
from jaxmpc.params import default_params
from jaxmpc.cli import sweep as sweep_cli
from sims import closed_loop, sweep

K_VALUES = (0.0, 0.06)
COMMANDS = ((0.3, 0.0, 0.0), (0.3, 0.0, 0.4))
SEEDS = (1,)
CHUNK = 3
CONFIG = sweep.SweepConfig(duration=1.0, t_start=0.1, t_ramp=0.4, velocity_noise=(0.05, 0.1), dtype="float64")
SPEC = sweep.SweepSpec(axes=(sweep.grid_axis("footsteps.k_feedback", K_VALUES),), commands=COMMANDS, seeds=SEEDS)


@pytest.fixture(scope="module")
def params():
    return default_params(jnp.float64)


# ---------------------------------------------------------------- specs (no simulation)


def test_leaf_names_are_the_parameter_leaves(params):
    leaves = sweep.leaf_names(params)
    assert leaves["footsteps.k_feedback"] == ()
    assert leaves["mpc.state_weights"] == (12,)
    assert leaves["wbc.foot_kp"] == () and leaves["swing.apex_height"] == () and leaves["mpc.mu"] == ()
    assert not any(k.startswith("timing") for k in leaves)
    assert len(leaves) == len(jax.tree_util.tree_leaves(params.replace(gait=None))), "all but the gait's integers"


@pytest.mark.parametrize(
    "name, message",
    [
        ("mpc.muu", "allowed"),
        ("footsteps", "allowed"),
        ("timing.dt", "allowed"),
        ("mpc.mu[0]", "scalar"),
        ("mpc.state_weights[12]", "use 1 integer(s) below [12]"),
        ("robot.inertia[1]", "use 2 integer(s) below [3, 3]"),
    ],
)
def test_unknown_leaves_and_bad_indices_raise(params, name, message):
    with pytest.raises(ValueError, match=re.escape(message)) as err:
        sweep.make_runs(sweep.SweepSpec(axes=(sweep.grid_axis(name, [1.0]),)), params)
    if message == "allowed":
        assert "footsteps.k_feedback" in str(err.value) and "mpc.state_weights[12]" in str(err.value)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: sweep.random_axis("mpc.mu", 0.9, 0.5), "low < high"),
        (lambda: sweep.random_axis("mpc.mu", 0.5, float("inf")), "low < high"),
        (lambda: sweep.random_axis("mpc.force_weight", 0.0, 1e-4, "loguniform"), "0 < low"),
        (lambda: sweep.random_axis("mpc.mu", 0.1, 0.9, "gaussian"), "uniform, loguniform"),
        (lambda: sweep.grid_axis("mpc.mu", []), "non-empty"),
        (lambda: sweep.grid_axis("mpc.mu", [0.5, float("nan")]), "finite"),
        (lambda: sweep.grid_axis("mpc.mu", [0.5, 0.5]), "distinct"),
    ],
)
def test_bad_axes_raise(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize(
    "spec, message",
    [
        (sweep.SweepSpec(axes=(sweep.random_axis("mpc.mu", 0.5, 0.9),)), "samples"),
        (sweep.SweepSpec(axes=(sweep.grid_axis("mpc.mu", [0.5]),), samples=4), "random axes only"),
        (sweep.SweepSpec(axes=(sweep.grid_axis("mpc.mu", [0.5]), sweep.grid_axis("mpc.mu", [0.7]))), "once"),
        (
            sweep.SweepSpec(axes=(sweep.grid_axis("mpc.state_weights", [2.0]),
                                  sweep.grid_axis("mpc.state_weights[2]", [5.0]))),
            "whole-array factor and by element",
        ),
        (sweep.SweepSpec(commands=((0.5, 0.0),)), "commands"),
        (sweep.SweepSpec(commands=()), "commands"),
        (sweep.SweepSpec(seeds=(0, -1)), "seeds"),
        (sweep.SweepSpec(seeds=(2, 2)), "seeds"),
        (sweep.SweepSpec(commands=((0.5, 0, 0), (0.5, 0, 0))), "coincide"),
    ],
)
def test_bad_specs_raise(params, spec, message):
    with pytest.raises(ValueError, match=message):
        sweep.make_runs(spec, params)


@pytest.mark.parametrize(
    "config, message",
    [
        (sweep.SweepConfig(duration=0.05), "multiple of dt_mpc"),
        (sweep.SweepConfig(duration=-1.0), "multiple of dt_mpc"),
        (sweep.SweepConfig(gait="moonwalk"), "walking_trot"),
        (sweep.SweepConfig(friction=0.0), "friction"),
        (sweep.SweepConfig(t_ramp=0.0), "t_ramp"),
        (sweep.SweepConfig(velocity_noise=(0.1, -0.1)), "velocity_noise"),
        (sweep.SweepConfig(window=(3.0, 6.0)), "window"),
        (sweep.SweepConfig(dtype="float16"), "dtype"),
        (sweep.SweepConfig(robot="go2"), "the config's robot 'go2' is not the parameters' 'solo12'"),
    ],
)
def test_bad_configs_raise(params, config, message):
    with pytest.raises(ValueError, match=message):
        config.check(params)


def test_grid_is_the_cartesian_product_with_stable_ids(params):
    axes = (sweep.grid_axis("footsteps.k_feedback", [0.0, 0.05]), sweep.grid_axis("mpc.mu", [0.5, 0.7, 0.9]))
    spec = sweep.SweepSpec(axes=axes, commands=((0.5, 0, 0), (0.0, 0.2, 0.3)), seeds=(0, 3))
    runs = sweep.make_runs(spec, params)
    assert list(runs.columns) == ["run_id", "footsteps.k_feedback", "mpc.mu", "vx", "vy", "wz", "seed"]
    assert len(runs) == 2 * 3 * 2 * 2 and runs.run_id.is_unique
    combos = set(map(tuple, runs[["footsteps.k_feedback", "mpc.mu", "vy", "seed"]].to_numpy()))
    assert len(combos) == len(runs)
    # the same runs in another order, or inside another sweep, keep their ids
    swapped = sweep.make_runs(sweep.SweepSpec(axes=axes[::-1], commands=spec.commands, seeds=spec.seeds), params)
    assert set(swapped.run_id) == set(runs.run_id)
    larger = sweep.SweepSpec(axes=(sweep.grid_axis("footsteps.k_feedback", [0.05, 0.1]), axes[1]),
                             commands=spec.commands, seeds=spec.seeds)
    shared = set(sweep.make_runs(larger, params).run_id) & set(runs.run_id)
    assert shared == set(runs.run_id[runs["footsteps.k_feedback"] == 0.05])
    assert sweep.run_id({"a": 0.1}, (1, 0, 0), 2) != sweep.run_id({"a": 0.1 + 1e-15}, (1, 0, 0), 2)


def test_random_axes_are_reproducible_in_range_and_crossed_with_the_grid(params):
    axes = (
        sweep.random_axis("mpc.mu", 0.3, 1.0),
        sweep.random_axis("mpc.force_weight", 1e-6, 1e-3, "loguniform"),
        sweep.grid_axis("swing.apex_height", [0.04, 0.06]),
    )
    spec = sweep.SweepSpec(axes=axes, samples=2000, sample_seed=7)
    runs = sweep.make_runs(spec, params)
    assert len(runs) == 2 * 2000
    mu, fw = runs["mpc.mu"].to_numpy(), runs["mpc.force_weight"].to_numpy()
    assert mu.min() >= 0.3 and mu.max() < 1.0 and fw.min() >= 1e-6 and fw.max() < 1e-3
    # log-uniform: the decades are equally filled; the same draws for both grid values
    assert abs(np.mean(np.log10(fw)) - (-4.5)) < 0.05 and abs(np.mean(mu) - 0.65) < 0.02
    a, b = runs[runs["swing.apex_height"] == 0.04], runs[runs["swing.apex_height"] == 0.06]
    np.testing.assert_array_equal(a["mpc.mu"].to_numpy(), b["mpc.mu"].to_numpy())
    again = sweep.make_runs(spec, params)
    assert list(again.run_id) == list(runs.run_id)
    other = sweep.make_runs(sweep.SweepSpec(axes=axes, samples=2000, sample_seed=8), params)
    assert not np.array_equal(other["mpc.mu"].to_numpy(), mu)


def test_batch_params_put_each_value_where_its_name_says(params):
    axes = (
        sweep.grid_axis("footsteps.k_feedback", [0.0, 0.08]),
        sweep.grid_axis("mpc.state_weights[2]", [3.0]),
        sweep.grid_axis("wbc.safety_q_limit", [0.5, 2.0]),
        sweep.grid_axis("robot.inertia[0,1]", [1e-4]),
    )
    runs = sweep.make_runs(sweep.SweepSpec(axes=axes), params)
    batched, leaves = sweep.batch_params(params, runs, [a.name for a in axes])
    assert leaves == ("footsteps.k_feedback", "mpc.state_weights", "robot.inertia", "wbc.safety_q_limit")
    for i, row in runs.iterrows():
        weights = np.asarray(params.mpc.state_weights).copy()
        weights[2] = row["mpc.state_weights[2]"]
        inertia = np.asarray(params.robot.inertia).copy()
        inertia[0, 1] = row["robot.inertia[0,1]"]
        expected = params.replace(
            footsteps=params.footsteps.replace(k_feedback=jnp.asarray(row["footsteps.k_feedback"])),
            mpc=params.mpc.replace(state_weights=jnp.asarray(weights)),
            wbc=params.wbc.replace(safety_q_limit=params.wbc.safety_q_limit * row["wbc.safety_q_limit"]),
            robot=params.robot.replace(inertia=jnp.asarray(inertia)),
        )
        member = batched.replace(
            footsteps=batched.footsteps.replace(k_feedback=batched.footsteps.k_feedback[i]),
            mpc=batched.mpc.replace(state_weights=batched.mpc.state_weights[i]),
            wbc=batched.wbc.replace(safety_q_limit=batched.wbc.safety_q_limit[i]),
            robot=batched.robot.replace(inertia=batched.robot.inertia[i]),
        )
        for got, want in zip(jax.tree_util.tree_leaves(member), jax.tree_util.tree_leaves(expected)):
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_command_profiles_are_ramps_and_seeds_perturb_the_base_velocity():
    profiles = sweep.command_profiles(COMMANDS, t_start=0.2, t_ramp=0.5)
    for i, c in enumerate(COMMANDS):
        ramp = joystick.ramp(c, t_ramp=0.5, t_start=0.2)
        one = jax.tree_util.tree_map(lambda x: x[i], profiles)
        for t in (0.0, 0.2, 0.45, 0.7, 3.0):
            np.testing.assert_allclose(joystick.command(one, t), joystick.command(ramp, t), atol=1e-15)
    noise = (0.05, 0.2)
    v = np.asarray(sweep.base_velocities([0, 4, 1], noise))
    np.testing.assert_array_equal(v[0], 0.0)
    std = np.array([0.05] * 3 + [0.2] * 3)
    np.testing.assert_allclose(v[1], std * np.random.default_rng(4).standard_normal(6), rtol=1e-15)
    np.testing.assert_array_equal(v[2], np.asarray(sweep.base_velocities([1], noise))[0])


def test_load_results_ignores_a_line_cut_by_an_interruption(tmp_path):
    path = tmp_path / "results.csv"
    assert sweep.load_results(path).empty
    path.write_text("run_id,x,fallen,fall_time\n0123456789012345,0.30000000000000004,False,inf\nabc,0.5,Tr")
    rows = sweep.load_results(path)
    assert list(rows.run_id) == ["0123456789012345"]
    assert rows.x[0] == 0.1 + 0.2 and rows.fall_time[0] == np.inf and not rows.fallen[0]


def test_a_folder_of_another_sweep_is_refused(tmp_path, params):
    (tmp_path / sweep.CONFIG_FILE).write_text(json.dumps(dict(duration=9.0)))
    with pytest.raises(ValueError, match="other shared settings"):
        sweep.run_sweep(SPEC, tmp_path, CONFIG, params=params, progress=False)



def _table(n_random):
    rng = np.random.default_rng(0)
    n = 3 * n_random
    return pd.DataFrame(dict(
        run_id=[f"r{i}" for i in range(n)], **{"mpc.mu": rng.uniform(0.3, 1.0, n)}, vx=np.repeat([0.0, 0.5, 1.0], n_random),
        vy=0.0, wz=0.0, seed=0, vx_error=rng.uniform(0, 0.1, n), vy_error=0.01, wz_error=0.1, height_error=0.001,
        fallen=rng.uniform(size=n) < 0.3, fall_time=np.inf, qp_failures=0, tau_peak=2.0, energy=3.0, safety_steps=0,
    ))


def test_plots_of_random_draws_and_of_nothing_varying(tmp_path):
    table = _table(200)
    written = sweep.plot_results(table, tmp_path)
    assert [os.path.basename(p) for p in written] == ["heatmap.png", "lines.png"]
    assert all(os.path.getsize(p) > 10_000 for p in written)
    (tmp_path / "vx").mkdir()
    lines = sweep.plot_results(table, tmp_path / "vx", columns=["vx"])
    assert [os.path.basename(p) for p in lines] == ["lines.png"]
    assert sweep.plot_results(table.iloc[:1], tmp_path) == []

@pytest.mark.parametrize(
    "argv, message",
    [
        (["--param", "mpc.mu"], "NAME=VALUES"),
        (["--param", "mpc.mu=lin:0:1"], "lin:A:B:N"),
        (["--param", "mpc.mu=uniform:0.2"], "uniform:LOW:HIGH"),
        (["--vx", "fast"], "a,b,c"),
        (["--chunk", "0"], "positive"),
        (["--window", "1"], "two"),
        (["--seeds", "0"], "seeds are N"),
        (["--seeds", "3:1"], "seeds are N"),
    ],
)
def test_bad_command_lines_name_the_argument(argv, message, capsys):
    parser = argparse.ArgumentParser()
    sweep_cli.add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(argv)
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--param", "mpc.mu=uniform:0:1"], "--samples is needed with a random --param (mpc.mu)"),
        (["--samples", "3"], "--samples applies to random --param"),
        (["--param", "mpc.mu=uniform:0.9:0.1", "--samples", "2"], "--param mpc.mu: a random range needs LOW < HIGH"),
        (["--window", "3,6", "--duration", "5"], "--window 3,6 ends after --duration 5"),
    ],
)
def test_inconsistent_options_name_their_flags(argv, message):
    parser = argparse.ArgumentParser()
    sweep_cli.add_arguments(parser)
    with pytest.raises(ValueError, match=re.escape(message)):
        sweep_cli.check(parser.parse_args(argv))


def test_command_line_builds_the_spec(params):
    parser = argparse.ArgumentParser()
    sweep_cli.add_arguments(parser)
    args = parser.parse_args([
        "--param", "footsteps.k_feedback=lin:0:0.1:3", "--param", "mpc.mu=uniform:0.3:0.9",
        "--param", "mpc.force_weight=log:1e-6:1e-4:3", "--samples", "2", "--vx", "0,0.5", "--wz", "0.1",
        "--seeds", "2", "--duration", "2", "--window", "1,2",
    ])
    assert sweep_cli.spec_from_args(parser.parse_args(["--seeds", "3:5"])).seeds == (3, 4)
    spec, config = sweep_cli.spec_from_args(args), sweep_cli.config_from_args(args)
    assert spec.axes[0].values == (0.0, 0.05, 0.1) and spec.axes[1].random
    np.testing.assert_allclose(spec.axes[2].values, [1e-6, 1e-5, 1e-4])
    assert spec.commands == ((0.0, 0.0, 0.1), (0.5, 0.0, 0.1)) and spec.seeds == (0, 1)
    assert config.duration == 2.0 and config.window == (1.0, 2.0)
    assert len(sweep.make_runs(spec, params)) == 3 * 2 * 3 * 2 * 2


# ---------------------------------------------------------------- closed-loop sweep


@pytest.fixture(scope="module")
def swept(params, tmp_path_factory):
    """The sweep interrupted after its first chunk, then resumed twice."""
    setup = closed_loop.make_setup(params)
    out = tmp_path_factory.mktemp("sweep")
    chunks = []
    kwargs = dict(params=params, setup=setup, on_chunk=chunks.append, progress=False)
    first = sweep.run_sweep(SPEC, out, CONFIG, CHUNK, max_chunks=1, **kwargs)
    after_first = sweep.load_results(out / sweep.RESULTS_FILE)
    second = sweep.run_sweep(SPEC, out, CONFIG, CHUNK, **kwargs)
    third = sweep.run_sweep(SPEC, out, CONFIG, CHUNK, **kwargs)
    return dict(out=out, setup=setup, first=first, second=second, third=third, after_first=after_first,
                chunks=chunks, results=sweep.load_results(out / sweep.RESULTS_FILE))


@pytest.fixture(scope="module")
def one_by_one(params, swept):
    """Each run alone: a batch of one, its parameters set by ``replace``, through closed_loop directly."""
    setup = swept["setup"]
    gait = gaits.library_gait(CONFIG.gait, params.timing)
    n_steps = CONFIG.n_mpc_steps(params.timing)
    std = np.repeat(CONFIG.velocity_noise, 3)

    @jax.jit
    def simulate(p, profile, base_velocity):
        state = closed_loop.init(setup, p, gait, 1)
        state = state.replace(data=state.data.replace(qvel=state.data.qvel.at[:, :6].add(base_velocity)))
        return closed_loop.run(setup, p, profile, state, n_steps)[1]

    rows = {}
    for k in K_VALUES:
        for command in COMMANDS:
            for seed in SEEDS:
                p = params.replace(footsteps=params.footsteps.replace(k_feedback=jnp.asarray(k)))
                ramp = joystick.ramp(command, t_ramp=CONFIG.t_ramp, t_start=CONFIG.t_start)
                profile = jax.tree_util.tree_map(lambda x: x[None], ramp)
                v0 = jnp.asarray(std * np.random.default_rng(seed).standard_normal(6))[None]
                m = closed_loop.metrics(jax.device_get(simulate(p, profile, v0)), params.robot.height)
                rows[sweep.run_id({"footsteps.k_feedback": k}, command, seed)] = {n: v[0] for n, v in m.items()}
    return rows


def test_sweep_metrics_equal_the_runs_made_one_by_one(swept, one_by_one):
    results = swept["results"].set_index("run_id")
    assert set(results.index) == set(one_by_one)
    for rid, want in one_by_one.items():
        got = results.loc[rid]
        for name in ("fallen", "qp_failures", "safety_steps"):
            assert got[name] == want[name], (rid, name)
        for name in ("vx_error", "vy_error", "wz_error", "height_error", "fall_time", "tau_peak", "energy"):
            np.testing.assert_allclose(got[name], want[name], rtol=1e-7, atol=1e-10, err_msg=f"{rid} {name}")
    # the runs did walk: no fall, and the forward run tracks its speed
    assert not results.fallen.any()
    straight = swept["results"][swept["results"].wz == 0.0]
    assert (straight.vx_error < 0.15).all()


def test_interrupted_sweep_resumes_without_redoing_or_losing_runs(params, swept):
    first, second, third = swept["first"], swept["second"], swept["third"]
    all_ids = set(sweep.make_runs(SPEC, params).run_id)
    assert (first["computed"], first["remaining"], first["chunks"]) == (CHUNK, len(all_ids) - CHUNK, 1)
    assert len(swept["after_first"]) == CHUNK
    assert (second["skipped"], second["computed"], second["remaining"]) == (CHUNK, len(all_ids) - CHUNK, 0)
    assert (third["skipped"], third["computed"], third["chunks"]) == (len(all_ids), 0, 0)
    assert second["compile_seconds"] == 0.0 and first["compile_seconds"] > 0.0
    computed = [rid for rows in swept["chunks"] for rid in rows.run_id]
    assert len(computed) == len(set(computed)) == len(all_ids) and set(computed) == all_ids
    results = swept["results"]
    assert len(results) == len(all_ids) and results.run_id.is_unique and set(results.run_id) == all_ids
    # the first chunk's rows are kept as written
    kept = results.set_index("run_id").loc[swept["after_first"].run_id]
    pd.testing.assert_frame_equal(kept.reset_index(), swept["after_first"])


def test_a_rerun_with_other_axes_is_refused(params, swept):
    other = sweep.SweepSpec(axes=(sweep.grid_axis("swing.apex_height", [0.05]),), commands=COMMANDS, seeds=SEEDS)
    with pytest.raises(ValueError, match="columns"):
        sweep.run_sweep(other, swept["out"], CONFIG, CHUNK, params=params, setup=swept["setup"], progress=False)


def test_command_line_resumes_the_finished_sweep_and_plots_it(swept, capsys):
    parser = argparse.ArgumentParser()
    sweep_cli.add_arguments(parser)
    argv = [
        "--param", "footsteps.k_feedback=0,0.06", "--vx", "0.3", "--wz", "0,0.4", "--seeds", "1:2",
        "--velocity-noise", "0.05,0.1", "--duration", "1", "--t-start", "0.1", "--t-ramp", "0.4",
        "--dtype", "float64", "--chunk", str(CHUNK), "--out", str(swept["out"]), "--format", "parquet", "--no-progress",
    ]
    figures = sweep_cli.run(parser.parse_args(argv))
    assert (figures["runs"], figures["skipped"], figures["computed"]) == (4, 4, 0)
    assert figures["rows"] == len(swept["results"])
    assert [os.path.basename(p) for p in figures["plots"]] == ["heatmap.png", "lines.png"]
    for p in figures["plots"]:
        assert os.path.getsize(p) > 10_000
    assert figures["summary"]["fallen_fraction"] == 0.0
    parquet = pd.read_parquet(swept["out"] / "results.parquet")
    pd.testing.assert_frame_equal(parquet, swept["results"])
    printed = capsys.readouterr().out
    assert "heatmap.png" in printed and "skipped 4" in printed
    only = sweep_cli.run(parser.parse_args(["--out", str(swept["out"]), "--plots-only"]))
    assert "runs" not in only and only["plots"] == figures["plots"]

def test_sweep_k_script_sweeps_4096_runs_and_plots_existing_results(params, swept, tmp_path, capsys):
    from jaxmpc import cli

    from conftest import load_experiment

    script = load_experiment("sweep_k")
    args = cli.build_parser().parse_args(script.command([]))
    runs = sweep.make_runs(sweep_cli.spec_from_args(args), params)
    assert len(runs) == 4096 and sweep_cli.config_from_args(args).duration == 5.0
    np.testing.assert_allclose(np.unique(runs["footsteps.k_feedback"]), np.linspace(0, 0.1, 16))
    np.testing.assert_allclose(np.unique(runs.vx), np.linspace(0, 1.0, 16))
    assert args.out == os.path.join("experiments", "results", "sweep_k")
    with pytest.raises(SystemExit, match="set by --k"):
        script.command(["--param", "footsteps.k_feedback=0.1"])
    out = tmp_path / "figures.json"
    assert script.main(["--out", str(swept["out"]), "--plots-only", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["rows"] == len(swept["results"])


def test_a_sweep_split_over_four_devices_equals_the_one_device_sweep(swept, tmp_path):
    """The same sweep in a child process with four host devices: its chunk of 3 runs is padded to 4, one
    run per device, and every run's metrics are those of the one-device chunk."""
    from test_parallel import run_on_four_devices

    out = run_on_four_devices(f"""
        import json, sys
        import jax
        jax.config.update("jax_enable_x64", True)
        sys.path.insert(0, "tests")
        from test_sweep import CHUNK, CONFIG, SPEC
        from sims import sweep
        figures = sweep.run_sweep(SPEC, {str(tmp_path)!r}, CONFIG, CHUNK, progress=False)
        print(json.dumps(dict(devices=figures["devices"], chunk_size=figures["chunk_size"], chunks=figures["chunks"])))
    """)
    assert out == dict(devices=4, chunk_size=4, chunks=1)
    split = sweep.load_results(tmp_path / sweep.RESULTS_FILE).set_index("run_id").sort_index()
    one = swept["results"].set_index("run_id").sort_index()
    assert list(split.index) == list(one.index)
    for name in ("fallen", "qp_failures", "safety_steps"):
        np.testing.assert_array_equal(split[name], one[name], err_msg=name)
    for name in ("vx_error", "vy_error", "wz_error", "height_error", "tau_peak", "energy"):
        np.testing.assert_allclose(split[name], one[name], rtol=1e-7, atol=1e-10, err_msg=name)
