"""Robustness in batch: survival and tracking under pushes, model error and noise (``jaxmpc bench robustness``).

Every run is one closed loop of :mod:`sims.closed_loop` from the standing
start, ramping to one command (default 0.5 m/s forward, walking trot), under
one disturbance of :mod:`sims.disturbances` of one size. A run's seed draws
what the size leaves open (push time and side, noise stream, step places)
and, for seeds above 0, an initial base velocity (normal, standard deviations
``velocity_noise``, MuJoCo's ``qvel`` convention, from a stream of its own),
so runs of one size differ even for kinds that draw nothing (friction,
payload); the draws are the same for every kind and size. The runs of an experiment are the
product of each kind's sizes with the seeds; they go through one compiled
batched rollout a chunk at a time (the last chunk padded with copies of its
last run), except that ``steps`` runs need box geoms in the model and run in
a set-up of their own (a second compilation), so flat-ground runs do not pay
for the boxes' contacts.

The controller keeps its nominal model unless the experiment's
``model_error`` is ``known``: then each run's controller is told that run's
payload and CoM offset (:func:`jaxmpc.params.with_payload`: its model, the
MPC's mass and inertia and the reference height include them), which
separates what the controller cannot do from what it is not told. The other
disturbances stay unknown to it either way.

A run *survives* when it has not fallen (:data:`sims.closed_loop.FALL_HEIGHT`,
:data:`sims.closed_loop.FALL_TILT`) by the end of the run. After each chunk
its rows go to ``results.csv`` in the output folder (flushed), so an
interruption loses at most one chunk; a rerun skips the runs already there
and refuses an output folder made with other shared settings
(``config.json``). At the end the table (``table.md``, ``table.csv``: per
kind and size, the survival rate and the mean tracking errors of the
survivors) and ``survival.png`` (survival and vx error against size, one
panel per kind) are written from the whole results file.

Public names:
  DEFAULT_DISTURBANCES      the kinds and sizes of the issue (tracker 13).
  TARGETS                   (kind, size, survival) the issue asks for.
  MODEL_ERRORS              whether the controller is told the payload and CoM offset.
  Config                    what every run of an experiment shares.
  make_runs(sizes, seeds)   the table of runs.
  initial_velocities(...)   the seeds' initial base velocities.
  simulate_chunk(...)       one chunk's rollout (jitted).
  compiled_chunk(...)       its executable for given shapes, compiled once per process.
  run_experiment(...)       the experiment, chunk by chunk, resumable.
  summarize(results)        the table: survival and errors per kind and size.
  plot_survival(table, out) survival.png.
  add_arguments(parser), run(args)   the command line.
"""

import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxmpc import argtypes
from jaxmpc import gait as gaits
from jaxmpc.params import STATE_WEIGHTS, default_params, with_payload, with_state_weights
from sims import closed_loop
from sims import disturbances as dist
from sims import sweep

__all__ = [
    "DEFAULT_DISTURBANCES",
    "TARGETS",
    "MODEL_ERRORS",
    "RESULTS_FILE",
    "CONFIG_FILE",
    "Config",
    "make_runs",
    "initial_velocities",
    "simulate_chunk",
    "compiled_chunk",
    "run_experiment",
    "summarize",
    "table_markdown",
    "plot_survival",
    "add_arguments",
    "run",
]

DEFAULT_DISTURBANCES = {
    "lateral_push": (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
    "friction": (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
    "payload": (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
    "noise": (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0),
}
"""Kinds and sizes of the issue: lateral push impulse [N s], friction mu,
payload [kg], noise level; eight sizes each, so 128 seeds make 1024 runs per
kind."""

TARGETS = (("lateral_push", 0.5, 0.95), ("friction", 0.5, 0.95))
"""(kind, size, survival) the issue asks for: 95 % at a 0.5 N s lateral push and at mu = 0.5."""

RESULTS_FILE = "results.csv"
CONFIG_FILE = "config.json"
_RUN_COLUMNS = ("run_id", "kind", "size", "seed")
MODEL_ERRORS = ("unknown", "known")
"""Values of ``Config.model_error``: whether the controller is told the inertial model error."""
_ADDED_CHOICES = {"model_error": MODEL_ERRORS, "mpc_weights": tuple(STATE_WEIGHTS)}
"""Settings of :class:`Config` added after the first result folders, with their allowed values.
At their default they are left out of ``config.json``, so those folders stay resumable."""
_TRACE_KEYS = ("t", "q", "v", "velocity", "command", "height", "fallen", "qp_status", "tau_peak", "energy",
               "safety_steps")


@dataclasses.dataclass(frozen=True)
class Config:
    """What every run of an experiment shares.

    Attributes:
      duration: simulated time per run [s] (a whole number of MPC steps).
      command: (vx, vy, wz) reached by a ramp [m/s, m/s, rad/s].
      t_start: rest before the ramp [s].
      t_ramp: ramp duration [s].
      gait: a gait of :data:`jaxmpc.gait.GAIT_NAMES`.
      friction: the set-up's foot/ground friction (runs of other kinds keep it).
      settings: :class:`sims.disturbances.Settings` (push window, steps, noise unit).
      step_boxes: box geoms of the ``steps`` set-up.
      velocity_noise: standard deviations of a seed's initial base velocity
        (linear [m/s], angular [rad/s]); seed 0 starts at rest.
      window: (t0, t1) [s] of the tracking errors (None: the second half).
      dtype: ``float32`` or ``float64``.
      model_error: ``unknown`` (the controller keeps the nominal model) or
        ``known`` (it is told each run's payload and CoM offset; module
        docstring).
      mpc_weights: the MPC's state weights, a name of
        :data:`jaxmpc.params.STATE_WEIGHTS` (``seed`` or ``later``).
    """

    duration: float = 5.0
    command: tuple = (0.5, 0.0, 0.0)
    t_start: float = 0.5
    t_ramp: float = 1.0
    gait: str = "walking_trot"
    friction: float = 1.0
    settings: dist.Settings = dist.Settings()
    step_boxes: int = 4
    velocity_noise: tuple = (0.1, 0.1)
    window: tuple = None
    dtype: str = "float32"
    model_error: str = "unknown"
    mpc_weights: str = "seed"

    def check(self, timing):
        """Raise ``ValueError`` for settings no experiment can run with."""
        n = self.duration / timing.dt_mpc
        if not (self.duration > 0 and abs(n - round(n)) < 1e-6):
            raise ValueError(f"duration must be a positive multiple of dt_mpc = {timing.dt_mpc} s, got {self.duration}")
        if len(self.command) != 3 or not np.all(np.isfinite(self.command)):
            raise ValueError(f"command must be three finite numbers (vx, vy, wz), got {self.command}")
        if not (self.t_start >= 0 and self.t_ramp > 0):
            raise ValueError(f"t_start must be >= 0 and t_ramp > 0 [s], got {self.t_start}, {self.t_ramp}")
        if self.gait not in gaits.GAIT_NAMES:
            raise ValueError(f"unknown gait {self.gait!r}; choose one of {', '.join(gaits.GAIT_NAMES)}")
        if not self.friction > 0:
            raise ValueError(f"friction must be positive, got {self.friction}")
        if int(self.step_boxes) != self.step_boxes or self.step_boxes < 1:
            raise ValueError(f"step_boxes must be a positive integer, got {self.step_boxes}")
        if len(self.velocity_noise) != 2 or not all(s >= 0 and np.isfinite(s) for s in self.velocity_noise):
            raise ValueError(f"velocity_noise must be two non-negative numbers (linear, angular), got {self.velocity_noise}")
        if self.window is not None and not (len(self.window) == 2 and 0 <= self.window[0] < self.window[1] <= self.duration):
            raise ValueError(f"window must be (t0, t1) with 0 <= t0 < t1 <= duration = {self.duration}, got {self.window}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        for name, allowed in _ADDED_CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        self.settings.check()

    def n_mpc_steps(self, timing) -> int:
        """MPC steps per run."""
        return int(round(self.duration / timing.dt_mpc))

    def record(self) -> dict:
        """The settings as JSON-ready values (``config.json``)."""
        out = dataclasses.asdict(self)
        out["command"] = [float(c) for c in self.command]
        out["velocity_noise"] = [float(v) for v in self.velocity_noise]
        out["window"] = None if self.window is None else [float(w) for w in self.window]
        out["settings"] = {k: list(v) if isinstance(v, tuple) else v for k, v in out["settings"].items()}
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for name in _ADDED_CHOICES:
            if out[name] == defaults[name]:
                del out[name]
        return out


def make_runs(sizes: dict, seeds) -> pd.DataFrame:
    """The runs: every kind's sizes crossed with the seeds, one row each.

    Args:
      sizes: ``{kind: sizes}`` (kinds of :data:`sims.disturbances.KINDS`).
      seeds: non-negative integers.

    Returns:
      columns ``run_id`` (:func:`sims.sweep.run_id` of ``{kind: size}``, the
      seed and no command), ``kind``, ``size``, ``seed``.

    Raises:
      ValueError: for no kinds, an unknown kind, a size refused by
        :func:`sims.disturbances.check_spec`, repeated sizes or bad seeds.
    """
    if not sizes:
        raise ValueError(f"give at least one disturbance; kinds: {', '.join(dist.KINDS)}")
    seeds = list(seeds)
    if not seeds or any(int(s) != s or s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct non-negative integers, got {seeds}")
    rows = []
    for kind, values in sizes.items():
        values = [float(v) for v in values]
        if not values or len(set(values)) != len(values):
            raise ValueError(f"disturbance {kind!r}: sizes must be a non-empty list of distinct numbers, got {values}")
        for size in values:
            dist.check_spec({kind: size})
            for seed in seeds:
                rows.append(dict(run_id=sweep.run_id({kind: size}, (), seed), kind=kind, size=size, seed=int(seed)))
    return pd.DataFrame(rows, columns=list(_RUN_COLUMNS))


def initial_velocities(seeds, velocity_noise, dtype=None):
    """(runs, 6) initial base velocities of the seeds (module docstring); zero for seed 0."""
    std = np.repeat(np.asarray(velocity_noise, dtype=float), 3)
    rows = [np.zeros(6) if s == 0 else std * np.random.default_rng([int(s), 1]).standard_normal(6) for s in seeds]
    return jnp.asarray(np.stack(rows), dtype=dtype)


@functools.partial(jax.jit, static_argnames=("n_mpc_steps", "model_error"))
def simulate_chunk(setup, params, profiles, gait, disturbance, base_velocity, n_mpc_steps: int,
                   model_error: str = "unknown") -> dict:
    """One chunk: the closed loops of :mod:`sims.closed_loop` under ``disturbance``, started
    with ``base_velocity`` (runs, 6) added to the base's ``qvel``; the trace entries the
    metrics read plus q, v. With ``model_error="known"`` each robot's controller runs on
    ``params`` with that robot's payload and CoM offset (:func:`jaxmpc.params.with_payload`)."""
    n = base_velocity.shape[0]
    axes = None
    if model_error == "known":
        params = jax.vmap(lambda m, c: with_payload(params, m, c))(disturbance.payload, disturbance.com_offset)
        axes = 0
    state = closed_loop.init(setup, params, gait, n, params_axes=axes, disturbance=disturbance)
    data = state.data.replace(qvel=state.data.qvel.at[:, :6].add(base_velocity.astype(state.data.qvel.dtype)))
    observer = jax.vmap(dist.init_observer)(disturbance, jax.vmap(closed_loop.measure)(data))
    state = state.replace(data=data, observer=observer)
    _, trace = closed_loop.run(setup, params, profiles, state, n_mpc_steps, params_axes=axes, disturbance=disturbance)
    return {k: trace[k] for k in _TRACE_KEYS}


_EXECUTABLES = []


def compiled_chunk(setup, params, profiles, gait, disturbance, base_velocity, n_mpc_steps: int,
                   model_error: str = "unknown"):
    """The compiled :func:`simulate_chunk` for these arguments' shapes, and its compile time [s].

    Compiled once per process for each set-up object, shapes and ``model_error``
    (0 s when it already was): call the executable with ``(setup, params,
    profiles, gait, disturbance, base_velocity)``.
    """
    leaves, treedef = jax.tree_util.tree_flatten((params, profiles, gait, disturbance, base_velocity))
    key = (treedef, tuple((np.shape(x), jnp.result_type(x)) for x in leaves), n_mpc_steps, model_error)
    for k, s, exe in _EXECUTABLES:
        if s is setup and k == key:
            return exe, 0.0
    t0 = time.perf_counter()
    exe = simulate_chunk.lower(setup, params, profiles, gait, disturbance, base_velocity,
                               n_mpc_steps=n_mpc_steps, model_error=model_error).compile()
    _EXECUTABLES.append((key, setup, exe))
    return exe, time.perf_counter() - t0


def _group(kind):
    return "steps" if kind == "steps" else "flat"


def _make_setup(params, config: Config, group: str):
    if group == "steps":
        return closed_loop.make_setup(params, friction=config.friction, steps=config.step_boxes)
    return closed_loop.make_setup(params, friction=config.friction)


def _max_delay(runs, dt):
    delays = runs.loc[runs.kind == "delay", "size"]
    return int(round(delays.max() / dt)) if len(delays) else 0


def run_experiment(sizes: dict, seeds, out_dir, config: Config = Config(), chunk_size: int = 1024,
                   setups: dict = None, max_chunks: int = None, progress: bool = True) -> dict:
    """Run every run not yet in ``out_dir/results.csv``, chunk by chunk.

    Args:
      sizes: ``{kind: sizes}`` (:func:`make_runs`).
      seeds: the seeds crossed with every size.
      out_dir: output folder (created): ``results.csv``, ``config.json``.
      config: what the runs share (:class:`Config`).
      chunk_size: runs simulated at once (a group with fewer runs uses its
        count, so its chunks share one compilation).
      setups: ``{"flat": Setup, "steps": Setup}`` to use (default: made
        from ``config``; pass the same objects to reuse compilations).
      max_chunks: stop after this many chunks (None: all).
      progress: show a progress bar.

    Returns:
      dict: ``runs``, ``skipped``, ``computed``, ``remaining``, ``chunks``,
      ``compile_seconds`` (lowering and compiling each group's chunk),
      ``run_seconds`` (simulating and writing), ``robot_seconds_per_second``
      and ``results`` (the file's path).

    Raises:
      ValueError: for bad runs or settings, or an output folder holding an
        experiment of other shared settings.
    """
    dtype = jnp.float64 if config.dtype == "float64" else jnp.float32
    params = with_state_weights(default_params(dtype), config.mpc_weights)
    config.check(params.timing)
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be a positive number of runs, got {chunk_size}")
    if max_chunks is not None and int(max_chunks) < 1:
        raise ValueError(f"max_chunks must be positive or None, got {max_chunks}")
    runs = make_runs(sizes, seeds)
    columns = [*_RUN_COLUMNS, *sweep.METRICS, "survived"]
    os.makedirs(out_dir, exist_ok=True)
    max_delay = _max_delay(runs, params.timing.dt)
    sweep.check_config(out_dir, dict(config.record(), max_delay=max_delay), what="robustness experiment")
    path = os.path.join(out_dir, RESULTS_FILE)
    done = set(sweep.load_results(path).run_id)
    todo = runs[~runs.run_id.isin(done)].reset_index(drop=True)
    n_mpc_steps = config.n_mpc_steps(params.timing)
    gait = gaits.library_gait(config.gait, params.timing)
    height = float(params.robot.height)
    setups = dict(setups or {})

    from tqdm.auto import tqdm

    bar = tqdm(total=len(runs), initial=len(runs) - len(todo), unit="run", disable=not progress, desc="robustness")
    compile_s = run_s = 0.0
    chunks = computed = 0
    try:
        for group in ("flat", "steps"):
            in_group = runs[runs.kind.map(_group) == group]
            part_todo = todo[todo.kind.map(_group) == group]
            if part_todo.empty:
                continue
            if group not in setups:
                setups[group] = _make_setup(params, config, group)
            setup = setups[group]
            size = min(int(chunk_size), len(in_group))
            profiles = sweep.command_profiles([config.command] * size, config.t_start, config.t_ramp, dtype)
            for start in range(0, len(part_todo), size):
                if max_chunks is not None and chunks >= int(max_chunks):
                    break
                part = part_todo.iloc[start:start + size]
                padded = pd.concat([part] + [part.iloc[-1:]] * (size - len(part)), ignore_index=True)
                w = dist.make_disturbances(setup, [{k: s} for k, s in zip(padded.kind, padded["size"])],
                                           padded.seed.tolist(), config.settings, max_delay=max_delay, dtype=dtype)
                velocity = initial_velocities(padded.seed.tolist(), config.velocity_noise, dtype)
                executable, seconds = compiled_chunk(setup, params, profiles, gait, w, velocity, n_mpc_steps,
                                                     config.model_error)
                compile_s += seconds
                t0 = time.perf_counter()
                trace = jax.device_get(executable(setup, params, profiles, gait, w, velocity))
                m = closed_loop.metrics(trace, height, config.window)
                rows = part.copy()
                for k in sweep.METRICS:
                    rows[k] = np.asarray(m[k])[: len(part)]
                rows["survived"] = ~rows["fallen"].astype(bool)
                sweep.append_rows(path, rows, columns)
                run_s += time.perf_counter() - t0
                chunks += 1
                computed += len(part)
                bar.update(len(part))
    finally:
        bar.close()
    return dict(
        runs=len(runs),
        skipped=len(runs) - len(todo),
        computed=computed,
        remaining=len(todo) - computed,
        chunks=chunks,
        compile_seconds=compile_s,
        run_seconds=run_s,
        robot_seconds_per_second=(computed * config.duration / run_s) if run_s > 0 else None,
        results=path,
    )


def summarize(results: pd.DataFrame) -> pd.DataFrame:
    """Per kind and size: ``runs``, ``survival`` (fraction), and over the survivors the mean
    ``vx_error``, ``vy_error``, ``wz_error``, ``height_error`` (NaN when none survived),
    plus ``qp_failures`` (mean over all runs)."""
    data = results.copy()
    data["survived"] = data["survived"].astype(str).str.lower().isin(("true", "1", "1.0"))
    rows = []
    for (kind, size), g in data.groupby(["kind", "size"], sort=False):
        alive = g[g.survived]
        row = dict(kind=kind, size=float(size), runs=len(g), survival=float(g.survived.mean()))
        for k in ("vx_error", "vy_error", "wz_error", "height_error"):
            row[k] = float(alive[k].mean()) if len(alive) else float("nan")
        row["qp_failures"] = float(g.qp_failures.mean())
        rows.append(row)
    table = pd.DataFrame(rows)
    order = {k: i for i, k in enumerate(dict.fromkeys(data.kind))}
    return table.sort_values(["kind", "size"], key=lambda c: c.map(order) if c.name == "kind" else c).reset_index(drop=True)


_UNITS = {"push": "N s", "lateral_push": "N s", "friction": "mu", "payload": "kg", "com_offset": "m",
          "torque_scale": "factor", "noise": "level", "delay": "s", "steps": "m"}


def table_markdown(table: pd.DataFrame) -> str:
    """The table as Markdown: kind, size, runs, survival [%], errors of the survivors."""
    lines = ["| disturbance | size | runs | survival [%] | vx error [m/s] | vy error [m/s] | wz error [rad/s] "
             "| height error [m] |", "|---|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.kind} | {r.size:g} {_UNITS[r.kind]} | {r.runs} | {100 * r.survival:.1f} | {r.vx_error:.3f} "
                     f"| {r.vy_error:.3f} | {r.wz_error:.3f} | {r.height_error:.4f} |")
    return "\n".join(lines) + "\n"


def plot_survival(table: pd.DataFrame, out_dir) -> str:
    """``survival.png``: survival [%] (with the 95 % line) and the survivors' vx error against size, per kind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(dict.fromkeys(table.kind))
    fig, axs = plt.subplots(2, len(kinds), figsize=(3.6 * len(kinds), 6.0), squeeze=False, sharex="col")
    for j, kind in enumerate(kinds):
        t = table[table.kind == kind].sort_values("size")
        ax = axs[0, j]
        ax.plot(t["size"], 100 * t.survival, marker="o")
        ax.axhline(95, color="gray", ls="--", lw=1)
        ax.set_ylim(-2, 102)
        ax.set_title(kind)
        ax.set_ylabel("survival [%]")
        ax.grid(alpha=0.3)
        ax = axs[1, j]
        ax.plot(t["size"], t.vx_error, marker="o", color="C1")
        ax.set_xlabel(f"size [{_UNITS[kind]}]")
        ax.set_ylabel("vx error of survivors [m/s]")
        ax.grid(alpha=0.3)
    runs = int(table.runs.sum())
    fig.suptitle(f"robustness: {runs} runs")
    fig.tight_layout()
    path = os.path.join(out_dir, "survival.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _targets(table: pd.DataFrame) -> list:
    out = []
    for kind, size, goal in TARGETS:
        row = table[(table.kind == kind) & np.isclose(table["size"], size)]
        survival = float(row.survival.iloc[0]) if len(row) else None
        out.append(dict(kind=kind, size=size, goal=goal, survival=survival,
                        met=None if survival is None else survival >= goal))
    return out


# ---------------------------------------------------------------- command line


def _disturbance(text):
    import argparse

    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or name not in dist.KINDS:
        raise argparse.ArgumentTypeError(
            f"a disturbance is KIND=SIZES with KIND one of {', '.join(dist.KINDS)}, got {text!r}")
    sizes = sweep.parse_values(values)
    try:
        for s in sizes:
            dist.check_spec({name: s})
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e))
    return name, tuple(sizes)


def _pair(text):
    import argparse

    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 2 or not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"must be two comma-separated numbers, got {text!r}")
    return values


def add_arguments(parser):
    """Options of ``jaxmpc bench robustness``."""
    d = dist.Settings()
    defaults = "; ".join(f"{k}={','.join(f'{v:g}' for v in s)}" for k, s in DEFAULT_DISTURBANCES.items())
    parser.add_argument(
        "--disturbance", action="append", type=_disturbance, default=None, metavar="KIND=SIZES",
        help="a kind of disturbance and its sizes (repeatable; sizes as a,b,c or lin:A:B:N). Kinds: "
             + "; ".join(f"{k}: {v}" for k, v in dist.KINDS.items()) + f". Default: {defaults}")
    parser.add_argument("--seeds", type=argtypes.positive_int, default=128,
                        help="seeds per size (push time and side, noise, steps; default 128)")
    parser.add_argument("--duration", type=argtypes.positive_float, default=5.0, help="simulated time per run [s] (default 5)")
    parser.add_argument("--vx", type=float, default=0.5, help="commanded forward speed [m/s] (default 0.5)")
    parser.add_argument("--vy", type=float, default=0.0, help="commanded lateral speed [m/s] (default 0)")
    parser.add_argument("--wz", type=float, default=0.0, help="commanded yaw rate [rad/s] (default 0)")
    parser.add_argument("--t-start", type=float, default=0.5, help="rest before the command ramp [s] (default 0.5)")
    parser.add_argument("--t-ramp", type=argtypes.positive_float, default=1.0, help="ramp to the command [s] (default 1)")
    parser.add_argument("--gait", choices=gaits.GAIT_NAMES, default="walking_trot", help="gait (default walking_trot)")
    parser.add_argument("--friction", type=argtypes.positive_float, default=1.0,
                        help="ground friction of the runs that do not change it (default 1.0)")
    parser.add_argument("--push-window", type=_pair, default=d.push_window, metavar="T0,T1",
                        help=f"a push starts at a uniform time in [T0, T1] s (default {d.push_window[0]:g},{d.push_window[1]:g})")
    parser.add_argument("--push-duration", type=argtypes.positive_float, default=d.push_duration,
                        help=f"push length [s] (default {d.push_duration:g})")
    parser.add_argument("--step-boxes", type=argtypes.positive_int, default=4, help="step boxes of a steps run (default 4)")
    parser.add_argument("--velocity-noise", type=_pair, default=(0.1, 0.1), metavar="LIN,ANG",
                        help="std of a seed's initial base velocity, linear [m/s] and angular [rad/s]; seed 0 starts "
                             "at rest (default 0.1,0.1)")
    parser.add_argument("--window", type=_pair, default=None, metavar="T0,T1",
                        help="time window of the tracking errors [s] (default: the second half of the run)")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="JAX dtype (default float32)")
    parser.add_argument("--model-error", choices=MODEL_ERRORS, default="unknown",
                        help="known: each run's controller is told its payload and CoM offset (its model, the MPC's "
                             "mass and inertia and the reference height include them); unknown: it keeps the nominal "
                             "model. Other disturbances stay unknown to it (default unknown)")
    parser.add_argument("--mpc-weights", choices=tuple(STATE_WEIGHTS), default="seed",
                        help="MPC state weights: seed (2020) or later (the original's later ones, a stiffer height "
                             "loop) (default seed)")
    parser.add_argument("--chunk", type=argtypes.positive_int, default=1024, help="runs simulated at once (default 1024)")
    parser.add_argument("--max-chunks", type=argtypes.positive_int, default=None,
                        help="stop after this many chunks (a rerun resumes; default: all)")
    parser.add_argument("--out", default=os.path.join("out", "robustness"),
                        help="output folder: results.csv, config.json, table.md, table.csv, survival.png "
                             "(default out/robustness)")
    parser.add_argument("--plots-only", action="store_true", help="only write the table and plot from --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args) -> Config:
    """The :class:`Config` of parsed arguments."""
    settings = dist.Settings(push_window=tuple(args.push_window), push_duration=args.push_duration)
    return Config(duration=args.duration, command=(args.vx, args.vy, args.wz), t_start=args.t_start,
                  t_ramp=args.t_ramp, gait=args.gait, friction=args.friction, settings=settings,
                  step_boxes=args.step_boxes, velocity_noise=tuple(args.velocity_noise), window=None if args.window is None else tuple(args.window),
                  dtype=args.dtype, model_error=args.model_error, mpc_weights=args.mpc_weights)


def sizes_from_args(args) -> dict:
    """``{kind: sizes}`` of parsed arguments (the defaults when none is given)."""
    if not args.disturbance:
        return dict(DEFAULT_DISTURBANCES)
    sizes = {}
    for kind, values in args.disturbance:
        if kind in sizes:
            raise ValueError(f"disturbance {kind!r} is given twice; give all its sizes at once")
        sizes[kind] = values
    return sizes


def run(args) -> dict:
    """Run (or resume) the experiment, write the table and plot, print them; return the figures.

    Returns a dict with the figures of :func:`run_experiment` (absent with
    ``--plots-only``), ``rows``, ``table`` (list of rows of
    :func:`summarize`), ``targets`` (survival at the sizes of
    :data:`TARGETS`), ``files`` (table and plot paths), the device and the
    JAX version.
    """
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    figures = {}
    if not args.plots_only:
        t0 = time.perf_counter()
        figures.update(run_experiment(sizes_from_args(args), range(args.seeds), args.out, config_from_args(args),
                                      chunk_size=args.chunk, max_chunks=args.max_chunks, progress=not args.no_progress))
        figures["wall_seconds"] = time.perf_counter() - t0
    path = os.path.join(args.out, RESULTS_FILE)
    if not os.path.exists(path):
        raise ValueError(f"no {RESULTS_FILE} in {args.out}")
    results = sweep.load_results(path)
    table = summarize(results)
    markdown = table_markdown(table)
    files = [os.path.join(args.out, "table.md"), os.path.join(args.out, "table.csv")]
    with open(files[0], "w") as f:
        f.write(markdown)
    table.to_csv(files[1], index=False)
    files.append(plot_survival(table, args.out))
    figures.update(rows=len(results), table=table.to_dict(orient="records"), targets=_targets(table), files=files)
    device = jax.devices()[0]
    figures["device"] = f"{device.platform}:{device.device_kind}"
    figures["jax_version"] = jax.__version__

    print(f"results            {path} ({len(results)} rows)")
    if "runs" in figures:
        print(f"runs               {figures['runs']} (skipped {figures['skipped']}, computed {figures['computed']}, "
              f"remaining {figures['remaining']}) in {figures['chunks']} chunks")
        print(f"compile time [s]   {figures['compile_seconds']:.1f}")
        print(f"run time [s]       {figures['run_seconds']:.1f}")
        if figures["robot_seconds_per_second"]:
            print(f"robot-s per s      {figures['robot_seconds_per_second']:.1f}")
    print(markdown, end="")
    for t in figures["targets"]:
        if t["survival"] is not None:
            print(f"target {t['kind']} {t['size']:g}: survival {100 * t['survival']:.1f} % "
                  f"(goal {100 * t['goal']:.0f} %: {'met' if t['met'] else 'NOT met'})")
    for p in files:
        print(f"wrote              {p}")
    return figures
