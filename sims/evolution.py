"""Evolution strategies on a tuning objective (tracker issue 21): evosax's CMA-ES and OpenAI-ES.

The peer of gradient tuning (:func:`sims.tuning.tune`) that needs no
derivative: a strategy of `evosax <https://github.com/RobertTLange/evosax>`_
samples a population of points in the optimiser coordinates of
:mod:`sims.tuning` around its mean, the objective scores every member on the
same batch of robots in one parallel batch (:func:`sims.tuning.sweep`:
members x robots rollouts, batched with ``vmap``), and the strategy moves
its mean (and, for CMA-ES, its step size and covariance) towards the better
members. One generation simulates ``population x robots x duration``
robot-seconds, so a strategy is compared with gradient tuning at equal
simulated robot-seconds by its number of generations.

Public names:
  STRATEGIES                 the strategies by name.
  make_strategy(...)         an evosax strategy and its parameters.
  evolve(...)                the loop: ask, score the population, tell; one history entry per generation.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from sims import tuning

__all__ = ["STRATEGIES", "make_strategy", "evolve"]

STRATEGIES = ("cma_es", "open_es")
"""``cma_es``: CMA-ES (Hansen), step size and covariance adapted; ``open_es``: OpenAI-ES (Salimans et al.
2017), antithetic draws, centred ranks, an adam step of the mean at a fixed standard deviation."""


def make_strategy(name: str, phi0: dict, population: int, sigma: float, lr: float = 0.05):
    """An evosax strategy searching around ``phi0`` (optimiser coordinates), and its parameters.

    Args:
      name: one of :data:`STRATEGIES`.
      phi0: the start (its pytree is the strategy's solution).
      population: members per generation (even for ``open_es``).
      sigma: initial standard deviation of the members around the mean (optimiser coordinates).
      lr: ``open_es``'s adam learning rate of the mean.

    Returns:
      ``(strategy, params)``.

    Raises:
      ValueError: for an unknown strategy, a population below 2 (odd for
        ``open_es``) or a non-positive sigma.
    """
    import optax
    from evosax.algorithms import CMA_ES, Open_ES

    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; choose one of {', '.join(STRATEGIES)}")
    if population < 2 or (name == "open_es" and population % 2):
        raise ValueError(f"the population must be at least 2 (even for open_es), got {population}")
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    if name == "cma_es":
        strategy = CMA_ES(population_size=population, solution=phi0)
        return strategy, strategy.default_params.replace(std_init=jnp.asarray(sigma))
    strategy = Open_ES(population_size=population, solution=phi0, optimizer=optax.adam(lr),
                       std_schedule=optax.constant_schedule(sigma))
    return strategy, strategy.default_params


def evolve(sweep_fn, objective, phi0: dict, strategy: str = "cma_es", *, population: int = 8,
           generations: int = 10, sigma: float = 0.1, lr: float = 0.05, scales: dict = None, seed: int = 0,
           chunk: int = None, progress: bool = True, callback=None):
    """Minimise ``objective`` with an evosax strategy from ``phi0``.

    The strategy searches ``z`` with ``phi = phi0 + scales * z`` (one scale
    per leaf, or per element), so that one ``sigma`` suits leaves of
    different ranges (a gain in seconds beside logarithms of weights).

    Args:
      sweep_fn: ``sweep_fn(objective, phis) -> (J, aux)`` (:func:`sims.tuning.sweep`, jitted or compiled
        for ``chunk`` points).
      objective: the objective every member is scored on (the same robots), or ``objective(g)`` giving
        generation ``g``'s (a fresh batch each generation, as :class:`sims.tuning.Resampled` gives the
        gradient; all of one structure and shapes, so one compiled program serves every generation).
      phi0: the start, in optimiser coordinates (:class:`sims.tuning.LeafSpec`).
      strategy, population, sigma, lr: see :func:`make_strategy` (sigma in ``z``).
      scales: path -> scale (a number or an array of the leaf's shape); missing: 1.
      generations: generations (>= 1).
      seed: the strategy's PRNG seed.
      chunk: members per parallel batch (:func:`sims.tuning.sweep_points`; default: the population).
      progress: show a tqdm progress bar.
      callback: ``callback(entry)`` after each generation.

    Returns:
      ``(phi, history)``: the strategy's final mean, and one dict per
      generation with ``generation``, ``mean`` (the mean it was sampled
      around, leaf -> list), ``best_loss`` and ``best_phi`` (its best
      member), ``mean_loss`` (the members' mean), ``fallen`` (robots fallen,
      all members), ``robot_seconds`` (simulated so far) and ``seconds``.

    Raises:
      ValueError: for fewer than one generation, or what :func:`make_strategy` refuses.
    """
    from tqdm import tqdm

    if generations < 1:
        raise ValueError(f"generations must be at least 1, got {generations}")
    phi0 = {p: np.asarray(x) for p, x in tuning.fresh_point(phi0).items()}
    scales = {p: np.broadcast_to(np.asarray((scales or {}).get(p, 1.0), float), np.shape(x)) for p, x in phi0.items()}
    dtypes = {p: x.dtype for p, x in phi0.items()}

    def point(z):
        return {p: jnp.asarray(phi0[p] + scales[p] * np.asarray(z[p]), dtypes[p]) for p in phi0}

    z0 = {p: jnp.zeros(np.shape(x)) for p, x in phi0.items()}
    es, es_params = make_strategy(strategy, z0, population, sigma, lr)
    key = jax.random.PRNGKey(seed)
    key, k_init = jax.random.split(key)
    state = es.init(k_init, z0, es_params)
    history, robot_seconds = [], 0.0
    bar = tqdm(total=generations, disable=not progress, desc=strategy, unit="generation")
    for g in range(generations):
        t0 = time.perf_counter()
        mean = point(es.get_mean(state))
        key, k_ask, k_tell = jax.random.split(key, 3)
        z, state = es.ask(k_ask, state, es_params)
        members = [point({p: x[i] for p, x in z.items()}) for i in range(population)]
        batch = objective(g) if callable(objective) else objective
        j, aux = tuning.sweep_points(sweep_fn, batch, members, chunk or population)
        robot_seconds += population * batch.robot_seconds
        # A member whose score is not finite ranks last.
        fitness = np.where(np.isfinite(j), j, np.inf)
        state, _ = es.tell(k_tell, z, jnp.asarray(fitness), state, es_params)
        best = int(np.argmin(fitness))
        entry = dict(
            generation=g,
            mean={p: np.asarray(x).tolist() for p, x in mean.items()},
            best_loss=float(fitness[best]),
            best_phi={p: np.asarray(x).tolist() for p, x in members[best].items()},
            mean_loss=float(np.mean(fitness)),
            fallen=int(np.sum(aux["fallen"])),
            robot_seconds=robot_seconds,
            seconds=time.perf_counter() - t0,
        )
        history.append(entry)
        if callback is not None:
            callback(entry)
        bar.set_postfix(best=f"{entry['best_loss']:.5g}")
        bar.update(1)
    bar.close()
    return tuning.fresh_point(point(es.get_mean(state))), history
