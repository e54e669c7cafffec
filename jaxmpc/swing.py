"""The foot trajectory generator of seed section 4.

Each of the four feet has a generator working in the world frame. For x and
y it fits, at every control step, a 5th-order polynomial from the foot's
state at t0 (position, velocity, acceleration) to the goal at t1 with zero
velocity and acceleration, and outputs its value at t0 + dt. As the seed
says, the state it is given is its own previous command (the 3D tracking
task of the inverse dynamics closes the loop), except at the start of a
swing, where it takes the measured foot position with zero velocity and
acceleration. The goal is locked t_lock before touch-down. z follows a fixed
6th-order polynomial with zero position, velocity and acceleration at both
ends and apex h at t1 / 2, raised by z_offset (the lowest foot in contact).

:func:`swing_step` is a pure ``step(state, ...) -> (state, command)`` on a
small pytree, batched over the four feet; it is safe under ``jit``, ``vmap``
and ``grad``.

Public functions and types:
  xy_polynomial: the 5th-order x / y polynomial (value, velocity, acceleration).
  z_polynomial: the 6th-order z polynomial.
  SwingState, init_swing_state: the generators' state.
  SwingCommand: position, velocity, acceleration commands (4, 3).
  swing_step: one control step of the four generators.
"""

import jax.numpy as jnp

from jaxmpc.params import SwingParams
from jaxmpc.pytree import pytree_dataclass

__all__ = [
    "xy_polynomial",
    "z_polynomial",
    "SwingState",
    "init_swing_state",
    "SwingCommand",
    "swing_step",
]


def xy_polynomial(position, velocity, acceleration, goal, duration, tau):
    """The 5th-order polynomial of seed section 4 for x (or y), evaluated at tau.

    p(0) = position, p'(0) = velocity, p''(0) = acceleration, p(duration) =
    goal, p'(duration) = p''(duration) = 0, with tau the time since t0
    (duration = t1 - t0). Evaluated in normalised time s = tau / duration so
    that the position involves no division.

    Args:
      position, velocity, acceleration: (...) state at t0 [m, m/s, m/s^2].
      goal: (...) target position at t1 [m].
      duration: (...) t1 - t0 [s], > 0.
      tau: (...) time since t0 [s].

    Returns:
      (p, p', p'') at tau, each (...) [m, m/s, m/s^2].
    """
    T = duration
    d = goal - position - velocity * T - 0.5 * acceleration * T**2
    e = (-velocity - acceleration * T) * T
    f = -acceleration * T**2
    c3 = 0.5 * (20 * d - 8 * e + f)
    c4 = 0.5 * (-30 * d + 14 * e - 2 * f)
    c5 = 0.5 * (12 * d - 6 * e + f)
    s = tau / T
    p = position + velocity * tau + 0.5 * acceleration * tau**2 + s**3 * (c3 + s * (c4 + s * c5))
    v = velocity + acceleration * tau + s**2 * (3 * c3 + s * (4 * c4 + 5 * s * c5)) / T
    a = acceleration + s * (6 * c3 + s * (12 * c4 + 20 * s * c5)) / T**2
    return p, v, a


def z_polynomial(apex_height, duration, t):
    """The 6th-order z polynomial of seed section 4: z = 64 h (s (1 - s))^3, s = t / t1.

    z(0) = z'(0) = z''(0) = 0, z(t1) = z'(t1) = z''(t1) = 0, z(t1 / 2) = h.
    Outside [0, t1] the foot is on the ground (z = 0).

    Args:
      apex_height: (...) h [m].
      duration: (...) swing duration t1 [s], > 0.
      t: (...) time since the start of the swing [s].

    Returns:
      (z, z', z'') at t, each (...) [m, m/s, m/s^2].
    """
    s = jnp.clip(t / duration, 0.0, 1.0)
    u = s * (1 - s)
    du = 1 - 2 * s
    z = 64 * apex_height * u**3
    dz = 192 * apex_height * u**2 * du / duration
    ddz = 384 * apex_height * u * (du**2 - u) / duration**2
    return z, dz, ddz


@pytree_dataclass
class SwingState:
    """State of the four foot trajectory generators (world frame).

    Attributes:
      position: (4, 2) x, y of each foot as given to its generator [m].
      velocity: (4, 2) [m/s].
      acceleration: (4, 2) [m/s^2].
      goal: (4, 2) current (possibly locked) touch-down target [m].
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    acceleration: jnp.ndarray
    goal: jnp.ndarray


def init_swing_state(feet_world) -> SwingState:
    """Generators at rest at the measured foot positions.

    Args:
      feet_world: (4, 3) foot positions or [m].
    """
    xy = jnp.asarray(feet_world)[:, :2]
    zero = jnp.zeros_like(xy)
    return SwingState(position=xy, velocity=zero, acceleration=zero, goal=xy)


@pytree_dataclass
class SwingCommand:
    """Commands of the four generators, in the world frame.

    Attributes:
      position: (4, 3) [x* y* z*] [m].
      velocity: (4, 3) [m/s].
      acceleration: (4, 3) [m/s^2].
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    acceleration: jnp.ndarray


def swing_step(state: SwingState, feet_world, goals_world, in_swing, t_elapsed, t_swing, z_offset,
               params: SwingParams, dt):
    """One control step of the four foot trajectory generators (seed section 4).

    A swing foot gets the x / y polynomial from its state to its goal and the
    z polynomial, evaluated at t0 + dt; its state becomes that command. Its
    goal follows ``goals_world`` until t0 > t1 - t_lock, then stays locked. A
    stance foot, or a foot at the first step of its swing (t0 < dt / 2), is
    (re)started from its measured position with zero velocity and
    acceleration; a stance foot's command is its measured position at rest.

    Args:
      state: generators' state.
      feet_world: (4, 3) measured foot positions or [m].
      goals_world: (4, 2) or (4, 3) touch-down targets in the world frame [m]
        (x, y used).
      in_swing: (4,) bool, True for feet in swing.
      t_elapsed: (4,) time since the swing started, t0 [s].
      t_swing: (4,) swing duration t1 [s].
      z_offset: () altitude of the ground, the lowest foot in contact [m].
      params: apex height h [m] and t_lock [s].
      dt: control period [s].

    Returns:
      (new state, :class:`SwingCommand`).
    """
    feet = jnp.asarray(feet_world)
    measured = feet[:, :2]
    goals = jnp.asarray(goals_world)[:, :2]
    swing = jnp.asarray(in_swing, bool)
    t0 = jnp.asarray(t_elapsed)
    t1 = jnp.asarray(t_swing)
    restart = ~swing | (t0 < 0.5 * dt)
    r = restart[:, None]
    x0 = jnp.where(r, measured, state.position)
    v0 = jnp.where(r, 0.0, state.velocity)
    a0 = jnp.where(r, 0.0, state.acceleration)
    goal = jnp.where((restart | (t0 <= t1 - params.t_lock))[:, None], goals, state.goal)
    # At least one control step left, so the last command lands on the goal at rest.
    remaining = jnp.maximum(t1 - t0, dt)[:, None]
    x, v, a = xy_polynomial(x0, v0, a0, goal, remaining, dt)
    safe_t1 = jnp.where(swing, t1, 1.0)
    z, dz, ddz = z_polynomial(params.apex_height, safe_t1, t0 + dt)
    s = swing[:, None]
    x = jnp.where(s, x, measured)
    v = jnp.where(s, v, 0.0)
    a = jnp.where(s, a, 0.0)
    command = SwingCommand(
        position=jnp.concatenate([x, jnp.where(swing, z + z_offset, feet[:, 2])[:, None]], axis=1),
        velocity=jnp.concatenate([v, jnp.where(swing, dz, 0.0)[:, None]], axis=1),
        acceleration=jnp.concatenate([a, jnp.where(swing, ddz, 0.0)[:, None]], axis=1),
    )
    return SwingState(position=x, velocity=v, acceleration=a, goal=goal), command
