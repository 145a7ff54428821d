"""Any evosax distribution-based evolution strategy as a parameter-exploring learner (optional
extra ``hrljax[evosax]``; evosax is imported only when a learner is built).

evosax strategies search the parameters theta of a deterministic policy by ask/tell, one
generation at a time; here one generation is one fit cycle of the control block, and its
population has one candidate per own episode (population size P = the block's
``n_episodes_per_fit``):

* ``init`` initialises the strategy at ``mean`` and asks for the first population ``[P, n]``;
* ``episode_start`` takes the next candidate: ``index = next``, ``theta = population[index]``,
  ``next = (next + 1) mod P``; ``act`` applies the policy with theta, ``act_mean`` with the
  strategy's mean; ``episode_info = index``, so the episode table pairs each return J with its
  candidate;
* ``fit`` gives the strategy the fitness of candidate c, ``f_c = -J_i`` of the valid row i whose
  index is c (evosax minimises, learners maximise), tells it, asks for the next population and
  sets ``next = 0``.

The candidates are taken in turn, modulo P, and ``next`` restarts at 0 only at a fit, so the P own
episodes of one fit cycle run P different candidates even when episodes without a fit came between
(an evaluation run, the unfitted tail of a learning run): with the block's fits, every candidate has
exactly one row. A fit where that does not hold (fewer valid rows, e.g. an empty dataset) leaves the
strategy's state as it was (an evosax strategy ranks a whole population), and still asks for a new
population.

Randomness: the learner state carries a PRNG key. ``init(key)`` splits ``key`` into
``(k_init, k_ask, key')``: ``strategy.init(k_init, mean, params)``, ``strategy.ask(k_ask, ...)``;
each fit splits the carried key into ``(k_tell, k_ask, key')`` and calls ``strategy.tell(k_tell,
...)`` then ``strategy.ask(k_ask, ...)``. ``episode_start`` draws nothing (its key is unused).

Dtypes: evosax computes in JAX's default float dtype. The learner runs every evosax call with JAX's
x64 mode set for the precision policy's compute dtype (``jax.enable_x64``: off for float32, on for
float64 and mixed) and keeps the strategy's state, its params, the population and theta in the
compute dtype (integers in the index dtype), so the default float32 policy gives the same bits with
x64 on or off, and float64 / mixed run evosax in float64. A strategy object passed in ready-made was
built for one dtype (its ``solution``'s): it is refused under a policy with another compute dtype.
"""
from __future__ import annotations

import dataclasses
import inspect
import numbers
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.learners.base import Array, Dataset, Learner, PyTree, compute_dataset, policy_obs, policy_params, valid_mask
from hrljax.policies import DeterministicPolicy
from hrljax.precision import FLOAT32, cast_numbers, compute_dtype, index_dtype, real_dtype

# the fields of an evosax strategy state that describe its search distribution (those present);
# the rest is bookkeeping (best so far, counters, optimiser moments), not ``learned``
DISTRIBUTION_FIELDS = ("mean", "std", "C", "B", "D", "M")


class EvosaxState(NamedTuple):
    """Learner state of :func:`evosax_strategy`.

    Attributes:
      strategy: the evosax strategy's state (a flax dataclass; its ``mean`` is flat ``[n]``).
      params: the evosax strategy's params (a flax dataclass), data like the state.
      population: ``[P, n]``, the candidates of the current fit cycle.
      theta: ``[n]``, the candidate of the current own episode.
      index: the current own episode's candidate (index dtype).
      next: the candidate the next own episode takes (index dtype, in [0, P)).
      key: the PRNG key of the next fit's tell and ask.
    """

    strategy: Any
    params: Any
    population: Array
    theta: Array
    index: Array
    next: Array
    key: Array


def distribution_based_names() -> tuple:
    """The names of evosax's distribution-based strategies (``evosax.algorithms.
    distribution_based_algorithms``, case-sensitive); raises ImportError without evosax."""
    return tuple(_algorithms())


def _algorithms() -> dict:
    try:
        from evosax.algorithms import distribution_based_algorithms
    except ImportError as err:
        raise ImportError("evosax_strategy needs evosax, which is not installed: pip install 'hrljax[evosax]' "
                          f"(evosax>=0.3,<0.4) ({err})") from err
    return distribution_based_algorithms


def evosax_strategy(name_or_strategy, policy: DeterministicPolicy, mean, population_size: int | None = None,
                    std: float | None = None, params: Any = None, gamma: float = 0.99, **strategy_kwargs) -> Learner:
    """An evosax distribution-based strategy as an episode-based learner (``needs_steps=False``);
    the cycle is in the module docstring.

    Args:
      name_or_strategy: a key of ``evosax.algorithms.distribution_based_algorithms`` (case-sensitive,
        e.g. ``"SNES"``, ``"CMA_ES"``, ``"Open_ES"``), or a strategy object built by the caller
        (then its population size and solution are used; ``strategy_kwargs`` must be empty).
      policy: a :class:`~hrljax.policies.DeterministicPolicy` over flat theta ``[n_params]``; the
        strategy's solution is that vector.
      mean: the initial mean ``[n_params]``.
      population_size: P, which must equal the control block's ``n_episodes_per_fit`` (checked when
        the fit is traced); required with a name.
      std: the initial search std, a number > 0: the strategy's ``params.std_init`` when it has one,
        else a constant ``std_schedule`` (strategies such as Open_ES that take their std from a
        schedule). ``None``: evosax's default.
      params: overrides of the strategy's ``default_params``: a dict ``{field: value}``, or a whole
        params object. Kept in the learner state as data.
      gamma: the learner's own discount factor (the control block uses it for J_i).
      **strategy_kwargs: more arguments of the strategy's constructor (``optimizer=optax.adam(...)``,
        ``use_antithetic_sampling=False``, ...).
    """
    algorithms = _algorithms()
    n = _check(name_or_strategy, policy, mean, population_size, std, gamma, algorithms)
    mean0 = np.asarray(mean, dtype=float).reshape(-1)
    if isinstance(name_or_strategy, str):
        label, cls = name_or_strategy, algorithms[name_or_strategy]
        kwargs = dict(strategy_kwargs)
        overrides = _std_override(label, cls, std, kwargs, params)
        make = _maker(label, cls, population_size, n, kwargs)
        P = population_size
    else:
        if strategy_kwargs:
            raise ValueError(f"evosax_strategy: a ready-made strategy takes no constructor arguments, got "
                             f"{sorted(strategy_kwargs)}")
        built = name_or_strategy
        label = type(built).__name__
        if population_size is not None and population_size != built.population_size:
            raise ValueError(f"evosax_strategy: population_size={population_size} but the strategy has "
                             f"population_size={built.population_size}")
        if built.num_dims != n:
            raise ValueError(f"evosax_strategy: the strategy's solution has {built.num_dims} parameters, the "
                             f"policy {n}")
        P = built.population_size
        make = _fixed(label, built)
        overrides = _std_override(label, type(built), std, None, params)
    where = f"evosax_strategy({label!r})"
    if params is not None and not isinstance(params, dict):
        if overrides:
            raise ValueError(f"{where}: give std or a whole params object, not both (std goes into params.std_init)")
        overrides = params  # a whole params object
    elif params:
        overrides = {**overrides, **params}

    def x64():
        return jax.enable_x64(np.dtype(compute_dtype()).itemsize == 8)

    def strategy_params(strategy):
        with jax.ensure_compile_time_eval():  # some strategies compute Python ints from them
            defaults = strategy.default_params
        if not isinstance(overrides, dict):
            return overrides
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(defaults)})
        if unknown:
            raise ValueError(f"{where}: params has no field(s) {unknown}; its fields are "
                             f"{[f.name for f in dataclasses.fields(defaults)]}")
        return defaults.replace(**{k: jnp.asarray(v, compute_dtype()) for k, v in overrides.items()})

    def init(key: Array) -> EvosaxState:
        strategy = make()
        k_init, k_ask, k_next = jax.random.split(key, 3)
        with x64():
            p = _canonical(strategy_params(strategy))
            es = strategy.init(k_init, jnp.asarray(mean0, compute_dtype()), p)
            population, es = strategy.ask(k_ask, _canonical(es), p)
        population, es = _canonical(population), _canonical(es)
        i0 = jnp.zeros((), index_dtype())
        return EvosaxState(es, p, population, population[0], i0, i0, k_next)

    def episode_start(s: EvosaxState, key: Array) -> EvosaxState:
        del key
        return s._replace(theta=s.population[s.next], index=s.next, next=(s.next + 1) % P)

    def apply(theta: Array, obs: Array) -> Array:
        return policy.apply(policy_params(theta), policy_obs(obs)).astype(real_dtype())

    def fit(s: EvosaxState, dataset: Dataset) -> EvosaxState:
        table = compute_dataset(dataset).episodes
        E = table.J.shape[0]
        if E != P:
            raise ValueError(f"{where}: its population_size {P} must equal the control block's n_episodes_per_fit "
                             f"(the fit's episode table has {E} rows): one candidate per own episode of a fit cycle")
        strategy = make()
        mask = valid_mask(dataset.n_episodes, E)
        slot = jnp.where(mask, table.info, P)  # invalid rows write out of range: dropped
        fitness = jnp.zeros((P,), compute_dtype()).at[slot].set(-table.J, mode="drop")
        rows = jnp.zeros((P,), index_dtype()).at[slot].add(1, mode="drop")
        complete = jnp.all(rows == 1)
        k_tell, k_ask, k_next = jax.random.split(s.key, 3)
        with x64():
            told, _ = strategy.tell(k_tell, s.population, fitness, s.strategy, s.params)
            es = jax.tree_util.tree_map(lambda new, old: jnp.where(complete, new, old), _canonical(told), s.strategy)
            population, es = strategy.ask(k_ask, es, s.params)
        return s._replace(strategy=_canonical(es), population=_canonical(population),
                          next=jnp.zeros((), index_dtype()), key=k_next)

    def learned(s: EvosaxState) -> dict:
        fields = {f.name for f in dataclasses.fields(s.strategy)}
        return {f: getattr(s.strategy, f) for f in DISTRIBUTION_FIELDS if f in fields}

    learner = Learner(init=init, episode_start=episode_start, act=lambda s, obs, key: apply(s.theta, obs), fit=fit,
                      episode_info=lambda s: s.index, gamma=float(gamma), needs_steps=False, name=f"evosax-{label}",
                      act_mean=lambda s, obs: apply(s.strategy.mean, obs), learned=learned)
    _check_shapes(where, learner, n, P)
    return learner


def _canonical(tree: PyTree) -> PyTree:
    """``tree`` with floating leaves in the compute dtype, signed integers in the index dtype and
    nothing weakly typed (evosax returns Python-scalar-born weak leaves, whose types would change
    from one fit to the next): :func:`hrljax.precision.cast_numbers`."""
    return cast_numbers(tree, compute_dtype())


def _maker(label, cls, population_size, n, kwargs):
    """``make()``: the strategy object for the current compute dtype (its dummy solution has that
    dtype), built once per dtype, outside any trace."""
    made = {}

    def build(dtype):
        with jax.ensure_compile_time_eval(), jax.enable_x64(dtype.itemsize == 8):
            try:
                return cls(population_size=population_size, solution=jnp.zeros((n,), dtype), **kwargs)
            except (AssertionError, TypeError, ValueError) as err:
                raise ValueError(f"evosax_strategy({label!r}): its constructor refused population_size="
                                 f"{population_size}, {sorted(kwargs)}: {err or type(err).__name__}") from err

    def make():
        dtype = np.dtype(compute_dtype())
        if dtype not in made:
            made[dtype] = build(dtype)
        return made[dtype]

    build(np.dtype(FLOAT32.compute))  # a bad argument fails now, not at the first trace
    return make


def _fixed(label, built):
    """``make()`` for a ready-made strategy: itself, refused under another compute dtype."""
    dtype = np.dtype(jnp.asarray(built.solution_flat).dtype)

    def make():
        if np.dtype(compute_dtype()) != dtype:
            raise ValueError(f"evosax_strategy({label!r}): the strategy was built with a {dtype} solution but the "
                             f"precision policy computes in {np.dtype(compute_dtype())}; pass its name instead, or "
                             "build it with a solution of the compute dtype")
        return built

    return make


def std_settable(cls) -> bool:
    """Whether :func:`evosax_strategy`'s ``std`` can be set for the strategy class ``cls``: it has
    ``params.std_init`` or a ``std_schedule`` constructor argument."""
    return "std_schedule" in inspect.signature(cls.__init__).parameters or "std_init" in _param_fields(cls)


def _std_override(label, cls, std, kwargs, params) -> dict:
    """The params override for ``std`` (``{"std_init": std}``), or ``{}`` after putting a constant
    ``std_schedule`` into the constructor's ``kwargs``; a ValueError when the strategy has neither."""
    if std is None:
        return {}
    ctor = inspect.signature(cls.__init__).parameters
    if kwargs is not None and "std_schedule" in ctor and "std_schedule" not in kwargs:
        import optax

        kwargs["std_schedule"] = optax.constant_schedule(float(std))
        return {}
    if "std_init" in _param_fields(cls):
        return {"std_init": float(std)}
    raise ValueError(f"evosax_strategy({label!r}): std={std!r} cannot be set (the strategy has neither "
                     "params.std_init nor a std_schedule argument); leave std=None or use params=")


def _param_fields(cls) -> set:
    """The field names of a strategy class's params (read from its module's ``Params`` dataclass)."""
    module = inspect.getmodule(cls)
    params_cls = getattr(module, "Params", None)
    return {f.name for f in dataclasses.fields(params_cls)} if dataclasses.is_dataclass(params_cls) else set()


def _check_shapes(where, learner, n, P):
    """The strategy's state must have one flat mean ``[n]`` and its population ``[P, n]`` (evosax's
    multi-population strategies keep several means)."""
    try:
        state = jax.eval_shape(learner.init, jax.random.PRNGKey(0))
    except (ValueError, TypeError) as err:
        if str(err).startswith("evosax_strategy"):
            raise
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{where}: the strategy cannot be initialised at a mean of shape ({n},) with a population "
                         f"of {P}: {first}") from err
    mean_shape = tuple(state.strategy.mean.shape)
    if mean_shape != (n,) or tuple(state.population.shape) != (P, n):
        raise ValueError(f"{where}: the strategy's mean has shape {mean_shape} and its population "
                         f"{tuple(state.population.shape)}, expected ({n},) and ({P}, {n}): only strategies "
                         "with one search distribution over the policy's flat parameters are supported")


def _check(name_or_strategy, policy, mean, population_size, std, gamma, algorithms) -> int:
    """The policy's parameter count; a ValueError names the first invalid argument."""
    if isinstance(name_or_strategy, str):
        if name_or_strategy not in algorithms:
            raise ValueError(f"evosax_strategy: unknown strategy {name_or_strategy!r}; choose one of "
                             f"{', '.join(algorithms)} (case-sensitive)")
        if isinstance(population_size, bool) or not isinstance(population_size, numbers.Integral) \
                or population_size < 1:
            raise ValueError(f"evosax_strategy: population_size must be a positive integer (the control block's "
                             f"n_episodes_per_fit), got {population_size!r}")
    else:
        from evosax.algorithms.distribution_based.base import DistributionBasedAlgorithm

        if not isinstance(name_or_strategy, DistributionBasedAlgorithm):
            raise ValueError("evosax_strategy: name_or_strategy must be a name of evosax's distribution-based "
                             f"strategies or one of their objects, got {type(name_or_strategy).__name__}")
    if not isinstance(policy, DeterministicPolicy):
        raise ValueError(f"evosax_strategy: policy must be a DeterministicPolicy, got {type(policy).__name__}")
    mean0 = np.asarray(mean, dtype=float).reshape(-1)
    if mean0.shape != (policy.n_params,):
        raise ValueError(f"evosax_strategy: mean must have the policy's {policy.n_params} parameters, got shape "
                         f"{np.shape(mean)}")
    if std is not None and (isinstance(std, bool) or not isinstance(std, numbers.Real) or not std > 0):
        raise ValueError(f"evosax_strategy: std must be a number > 0 (or None), got {std!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, numbers.Real) or not 0 <= gamma <= 1:
        raise ValueError(f"evosax_strategy: gamma must be a number in [0, 1], got {gamma!r}")
    return policy.n_params
