"""Tests of jaxmpc.gait: eqs. 18-19 of the seed, the library, switching and timing."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import gait as G
from jaxmpc.params import Timing

TIMING = Timing()  # horizon 16, 6 rows, as in eq. 18

GAIT0 = [[1, 1, 1, 1, 1], [7, 1, 0, 0, 1], [1, 1, 1, 1, 1], [7, 0, 1, 1, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0]]
GAIT1 = [[7, 1, 0, 0, 1], [1, 1, 1, 1, 1], [7, 0, 1, 1, 0], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0]]
GAIT2 = [[6, 1, 0, 0, 1], [1, 1, 1, 1, 1], [7, 0, 1, 1, 0], [1, 1, 1, 1, 1], [1, 1, 0, 0, 1], [0, 0, 0, 0, 0]]
GAIT3 = [[5, 1, 0, 0, 1], [1, 1, 1, 1, 1], [7, 0, 1, 1, 0], [1, 1, 1, 1, 1], [2, 1, 0, 0, 1], [0, 0, 0, 0, 0]]


@functools.lru_cache(maxsize=None)
def jitted(timing):
    return dict(
        roll=jax.jit(lambda s: G.roll(s, timing)),
        switch=jax.jit(lambda s, g: G.switch_gait(s, g, timing)),
        init=jax.jit(lambda g: G.init_gait_state(g, timing)),
        timing=jax.jit(lambda s, t: G.phase_timing(s, timing, t)),
        sequence=jax.jit(lambda g: G.contact_sequence(g, timing.horizon)),
    )


def pattern_of(matrix):
    """The periodic contact pattern of a gait matrix, (T, 4) numpy."""
    m = np.asarray(matrix)
    return np.repeat(m[:, 1:], m[:, 0], axis=0)


def rle_matrix(seq, rows):
    """Independent run-length encoding of a (T, 4) window into a (rows, 5) matrix."""
    out = []
    for row in seq:
        if out and list(out[-1][1:]) == list(row):
            out[-1][0] += 1
        else:
            out.append([1, *row])
    return np.array(out + [[0] * 5] * (rows - len(out)))


def test_eq18_gait_rolls_to_eq19():
    gait0 = G.make_gait(GAIT0, TIMING)
    np.testing.assert_array_equal(G.gait_matrix(gait0), GAIT0)
    state = G.init_gait_state(gait0, TIMING)
    for expected in (GAIT1, GAIT2, GAIT3):
        state = G.roll(state, TIMING)
        np.testing.assert_array_equal(G.gait_matrix(state.gait), expected)
    assert not state.overflow


def test_library_walking_trot_is_eq18():
    np.testing.assert_array_equal(G.gait_matrix(G.library_gait("walking_trot", TIMING)), GAIT0)


@pytest.mark.parametrize("horizon", [16, 24])
@pytest.mark.parametrize("name", G.GAIT_NAMES)
def test_library_gaits_roll_like_a_sliding_window(name, horizon):
    timing = Timing(horizon=horizon)
    fns = jitted(timing)
    gait = G.library_gait(name, timing)
    m = np.asarray(G.gait_matrix(gait))
    assert m[:, 0].sum() == horizon
    pattern = pattern_of(m)
    n = horizon // 2
    expected_patterns = {
        "walking_trot": [1111] + [1001] * (n - 1) + [1111] + [110] * (n - 1),
        "trot": [1001] * n + [110] * n,
        "pacing": [1010] * n + [101] * n,
        "bounding": [1100] * n + [11] * n,
        "walk": sum(([code] * (horizon // 4) for code in (111, 1011, 1101, 1110)), []),
        "static": [1111] * horizon,
    }[name]
    codes = pattern @ np.array([1000, 100, 10, 1])
    np.testing.assert_array_equal(codes, expected_patterns)
    state = fns["init"](gait)
    for s in range(1, 2 * horizon + 1):
        state = fns["roll"](state)
        window = np.roll(pattern, -s, axis=0)
        np.testing.assert_array_equal(G.gait_matrix(state.gait), rle_matrix(window, timing.gait_rows))
        np.testing.assert_array_equal(fns["sequence"](state.gait), window)
    assert not state.overflow


def test_random_gaits_roll_like_a_sliding_window():
    rng = np.random.default_rng(1)
    timing = Timing(horizon=12, gait_rows=8)
    fns = jitted(timing)
    for _ in range(5):
        cuts = np.sort(rng.choice(np.arange(1, 12), size=3, replace=False))
        durations = np.diff(np.concatenate([[0], cuts, [12]]))
        contacts = rng.integers(0, 2, size=(4, 4))
        gait = G.make_gait(np.concatenate([durations[:, None], contacts], 1), timing)
        pattern = pattern_of(np.concatenate([durations[:, None], contacts], 1))
        state = fns["init"](gait)
        for s in range(1, 13):
            state = fns["roll"](state)
            np.testing.assert_array_equal(G.gait_matrix(state.gait), rle_matrix(np.roll(pattern, -s, 0), 8))


def test_make_gait_merges_identical_phases_and_pads():
    gait = G.make_gait([[4, 1, 0, 0, 1], [4, 1, 0, 0, 1], [8, 0, 1, 1, 0]], TIMING)
    np.testing.assert_array_equal(G.gait_matrix(gait)[:3], [[8, 1, 0, 0, 1], [8, 0, 1, 1, 0], [0, 0, 0, 0, 0]])
    assert gait.rows == 6


@pytest.mark.parametrize(
    "matrix, message",
    [
        ([[8, 1, 0, 0, 1], [7, 0, 1, 1, 0]], "fill the horizon"),
        ([[8, 1, 0, 0, 1], [9, 0, 1, 1, 0]], "fill the horizon"),
        ([[8, 1, 0, 2, 1], [8, 0, 1, 1, 0]], "0 \\(swing\\) or 1"),
        ([[8, 1, 0, 0.5, 1], [8, 0, 1, 1, 0]], "0 \\(swing\\) or 1"),
        ([[8.5, 1, 0, 0, 1], [7.5, 0, 1, 1, 0]], "non-negative integers"),
        ([[-1, 1, 0, 0, 1], [17, 0, 1, 1, 0]], "non-negative integers"),
        ([[8, 1, 0, 0], [8, 0, 1, 1]], "shape"),
        ([8, 1, 0, 0, 1], "shape"),
        ([[8, 1, 0, 0, 1], [8, 0, 1, 1]], "\\(phases, 5\\)"),
        (np.zeros((0, 5)), "shape"),
        ([[8, 1, 0, 0, 1], [0, 0, 0, 0, 0], [8, 0, 1, 1, 0]], "pad the end"),
        ([[8, 1, 0, np.nan, 1], [8, 0, 1, 1, 0]], "finite"),
        ([[2, 1, 0, 0, 0], [2, 0, 1, 0, 0], [2, 0, 0, 1, 0], [2, 0, 0, 0, 1]] * 2, "rows"),
    ],
)
def test_make_gait_refuses_malformed_gaits(matrix, message):
    with pytest.raises(ValueError, match=message):
        G.make_gait(matrix, TIMING)


def test_make_gait_refuses_traced_input_and_library_checks_horizon():
    with pytest.raises(ValueError, match="concrete"):
        jax.jit(lambda m: G.make_gait(m, TIMING))(jnp.asarray(GAIT0))
    with pytest.raises(ValueError, match="even horizon"):
        G.gait_library(Timing(horizon=15))
    with pytest.raises(ValueError, match="unknown gait"):
        G.library_gait("gallop", TIMING)


def test_library_stack_and_select():
    library = G.gait_library(TIMING)
    assert library.durations.shape == (len(G.GAIT_NAMES), 6)
    for i, name in enumerate(G.GAIT_NAMES):
        selected = jax.jit(G.select_gait)(library, i)
        np.testing.assert_array_equal(G.gait_matrix(selected), G.gait_matrix(G.library_gait(name, TIMING)))


def reference_timeline(old, new, switch_step, total):
    """Absolute contact timeline: old gait, then new from the period boundary after the switch."""
    period = old.shape[0]
    boundary = (switch_step // period + 1) * period
    return np.stack([old[t % period] if t < boundary else new[t % period] for t in range(total)])


def test_switch_at_end_of_period_with_traced_index_under_vmap():
    library = G.gait_library(TIMING)
    horizon = TIMING.horizon
    patterns = [pattern_of(G.gait_matrix(G.library_gait(n, TIMING))) for n in G.GAIT_NAMES]
    cases = [(0, 1, 5), (1, 4, 0), (4, 2, 15), (2, 3, 9), (5, 0, 3), (3, 3, 7)]  # (from, to, switch step)
    start = jnp.array([c[0] for c in cases])
    target = jnp.array([c[1] for c in cases])
    switch_at = jnp.array([c[2] for c in cases])
    total = 3 * horizon

    @jax.jit
    @functools.partial(jax.vmap, in_axes=(0, 0, 0))
    def run(start, target, switch_at):
        state = G.init_gait_state(G.select_gait(library, start), TIMING)

        def body(state, t):
            state = jax.lax.cond(t == switch_at, lambda s: G.switch_gait(s, G.select_gait(library, target), TIMING),
                                 lambda s: s, state)
            # Asking again for the gait already chosen changes nothing.
            state = jax.lax.cond(t > switch_at, lambda s: G.switch_gait(s, G.select_gait(library, target), TIMING),
                                 lambda s: s, state)
            window = G.contact_sequence(state.gait, horizon)
            return G.roll(state, TIMING), (window, state.overflow)

        return jax.lax.scan(body, state, jnp.arange(total))[1]

    windows, overflow = run(start, target, switch_at)
    assert not np.any(overflow)
    for b, (i, j, s) in enumerate(cases):
        switched = reference_timeline(patterns[i], patterns[j], s, total + horizon)
        unswitched = reference_timeline(patterns[i], patterns[i], s, total + horizon)
        for t in range(total):
            # Before the request the horizon cannot know of the new gait.
            timeline = switched if t >= s else unswitched
            np.testing.assert_array_equal(windows[b, t], timeline[t:t + horizon], err_msg=f"case {b} step {t}")


def test_switch_overflow_is_flagged():
    timing = Timing(gait_rows=4)
    fns = jitted(timing)
    a = G.make_gait([[10, 1, 0, 0, 1], [2, 1, 1, 1, 1], [4, 0, 1, 1, 0]], timing)
    b = G.make_gait([[4, 1, 0, 1, 0], [12, 0, 1, 0, 1]], timing)
    state = fns["init"](a)
    for _ in range(8):
        state = fns["roll"](state)
    assert not state.overflow
    assert fns["switch"](state, b).overflow
    state = fns["init"](a)
    for _ in range(2):
        state = fns["roll"](state)
    assert not fns["switch"](state, b).overflow


def brute_force_timing(timeline, t, horizon):
    """Steps spent in the current phase before t, and steps left (within the horizon), per foot."""
    elapsed, remaining = [], []
    for foot in range(4):
        status = timeline[t, foot]
        e = 0
        while timeline[t - e - 1, foot] == status:
            e += 1
        r = 0
        while r < horizon and timeline[t + r, foot] == status:
            r += 1
        elapsed.append(e)
        remaining.append(r)
    return np.array(elapsed), np.array(remaining)


@pytest.mark.parametrize("name", ["walking_trot", "trot", "bounding", "walk"])
def test_phase_timing_matches_brute_force(name):
    fns = jitted(TIMING)
    horizon, dt = TIMING.horizon, TIMING.dt_mpc
    gait = G.library_gait(name, TIMING)
    pattern = pattern_of(G.gait_matrix(gait))
    timeline = np.concatenate([pattern] * 6)  # periods -2 .. 3
    state = fns["init"](gait)
    for t in range(2 * horizon):
        sub = 0.25 * dt
        out = fns["timing"](state, sub)
        e, r = brute_force_timing(timeline, t + 2 * horizon, horizon)
        np.testing.assert_array_equal(out.contact, pattern[t % horizon])
        np.testing.assert_allclose(out.elapsed, e * dt + sub, atol=1e-12)
        np.testing.assert_allclose(out.remaining, r * dt - sub, atol=1e-12)
        np.testing.assert_allclose(out.duration, (e + r) * dt, atol=1e-12)
        np.testing.assert_allclose(out.swing_remaining, np.where(out.contact == 0, r * dt - sub, 0), atol=1e-12)
        np.testing.assert_allclose(out.stance_remaining, np.where(out.contact == 1, r * dt - sub, 0), atol=1e-12)
        state = fns["roll"](state)


def test_phase_timing_of_a_foot_that_never_lifts():
    fns = jitted(TIMING)
    state = fns["init"](G.library_gait("static", TIMING))
    for _ in range(3):
        state = fns["roll"](state)
    out = fns["timing"](state, 0.0)
    np.testing.assert_array_equal(out.contact, 1)
    np.testing.assert_allclose(out.remaining, TIMING.horizon * TIMING.dt_mpc)
    np.testing.assert_allclose(out.swing_remaining, 0.0)
