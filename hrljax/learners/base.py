"""Learner interface and the fixed-capacity dataset a control block hands to ``fit``.

A learner is an immutable record of pure functions, in the style of optax's
``GradientTransformation`` and evosax's ask/tell strategies: hyper-parameters are closed over as
static Python values, everything that changes lives in the learner-state pytree.

Learners *maximise* the return. Gradient learners take an optax ``GradientTransformation`` and
feed it the *negated* ascent direction, so that any optax optimiser (which minimises) can be used.

Dtypes follow the precision policy (:mod:`hrljax.precision`), read when the functions are traced:
``init`` creates the learned parameters in the compute dtype; ``act`` evaluates the policy in the
compute dtype too (:func:`policy_params`) and returns the action in the real dtype (discrete
actions in the index dtype); ``fit`` first casts the dataset's floating fields to the compute dtype
(:func:`compute_dataset`) and computes every statistic in it; counters and indices are in the
index dtype.
"""
from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from hrljax.precision import cast_floats, compute_dtype, index_dtype, real_dtype
from hrljax.rows import Rows, read_rows

Array = jax.Array
PyTree = Any


class StepBuffer(NamedTuple):
    """Transitions ``(s, a, r, s', absorbing, last)`` of a control block, capacity ``C``.

    Rows ``[0, Dataset.n_steps)`` are valid, in the order they were recorded; an own episode
    ends at a row with ``last = True``. ``last`` is the block's own flag (env last OR its own
    horizon / termination), ``absorbing`` likewise (env absorbing OR termination condition).

    ``packed``: the same rows as a control block stores them, one vector
    ``[s, a, r, s', absorbing, last]`` per row (:func:`pack_step`), or None. A fit that reads the
    buffer a chunk at a time (:func:`step_rows`) then slices only the chunk's rows out of it,
    instead of the whole capacity's columns (a flat agent's 200 000 rows: 10 MB per fit). In a
    fit of one lane of a batch, ``packed`` is a :class:`~hrljax.rows.LaneRows` view of the
    batch's buffer, and the other fields are read from the lane only where a fit uses them.
    """

    s: Array  # [C, ds] real dtype
    a: Array  # [C, da] real dtype (index dtype for discrete actions)
    r: Array  # [C] real dtype
    s_next: Array  # [C, ds] real dtype
    absorbing: Array  # [C] bool
    last: Array  # [C] bool
    packed: Optional[Rows] = None  # [C, 2 ds + da + 3]: the rows packed (pack_step), when stored so


def pack_step(s, a, r, s_next, absorbing, last) -> Array:
    """One step row ``[s, a, r, s', absorbing, last]`` as one vector of the real dtype.

    A control block stores its dataset so, so that recording a transition is one row write per
    cycle (:func:`hrljax.rows.set_row`) instead of one per field (measured with scatters: 2.4 ->
    0.8 us for 100 experiments); exact: actions and flags are small integers."""
    real = lambda x: jnp.ravel(x).astype(real_dtype())  # noqa: E731
    return jnp.concatenate([real(s), real(a), real(r), real(s_next), real(absorbing), real(last)])


def unpack_steps(rows: Array, ds: int, a_shape: tuple, a_dtype) -> StepBuffer:
    """The :class:`StepBuffer` of packed rows ``rows`` ``[n, W]`` (:func:`pack_step`): states of
    ``ds`` entries, actions of shape ``a_shape`` and dtype ``a_dtype`` (``packed`` left None)."""
    n, da = rows.shape[0], math.prod(a_shape)
    col = lambda k: rows[:, k]  # noqa: E731
    return StepBuffer(s=rows[:, :ds], a=rows[:, ds:ds + da].reshape((n,) + tuple(a_shape)).astype(a_dtype),
                      r=col(ds + da), s_next=rows[:, ds + da + 1:2 * ds + da + 1],
                      absorbing=col(2 * ds + da + 1) > 0.5, last=col(2 * ds + da + 2) > 0.5)


def step_rows(steps: StepBuffer, start: Array, size: int) -> StepBuffer:
    """Rows ``[start, start + size)`` of ``steps`` (``start`` may be traced; ``size`` static),
    sliced out of the packed rows when the buffer has them, else out of every field. The same
    values either way."""
    if steps.packed is None:
        return StepBuffer(*(jax.lax.dynamic_slice_in_dim(x, start, size) for x in steps[:6]))
    rows = read_rows(steps.packed, start, size).astype(steps.s.dtype)  # packed rows keep their dtype
    return unpack_steps(rows, steps.s.shape[1], steps.a.shape[1:], steps.a.dtype)


class EpisodeTable(NamedTuple):
    """One row per completed own episode of the control block, capacity ``E``.

    ``J[i] = sum_t gamma^t r_{i,t}`` with the learner's own ``gamma`` (t counted in the block's
    own steps from 0), accumulated online so episode-based learners never need the step buffer.
    ``info`` is whatever ``Learner.episode_info`` returned at the episode's end (for parameter-
    exploring learners the policy parameters theta drawn at that episode's start).
    """

    J: Array  # [E] compute dtype
    info: PyTree  # pytree, leading dim E


class Dataset(NamedTuple):
    steps: StepBuffer
    n_steps: Array  # index-dtype scalar: number of valid rows of ``steps``
    episodes: EpisodeTable
    n_episodes: Array  # index-dtype scalar: number of valid rows of ``episodes``


class Learner(NamedTuple):
    """A learning algorithm together with its policy, as pure functions.

    Attributes:
      init: ``init(key) -> state``; the initial learner state (policy parameters, optimiser
        state, the current theta of a parameter-exploring learner, ...).
      episode_start: ``episode_start(state, key) -> state``; called at the start of each of the
        block's own episodes (parameter-exploring learners draw theta here).
      act: ``act(state, obs, key) -> action``; ``obs`` is the control block's 1-D state
        (concatenated inputs); the learner applies its own feature map.
      fit: ``fit(state, dataset) -> state``; one update from a :class:`Dataset`.
      episode_info: ``episode_info(state) -> pytree`` stored per own episode in the
        dataset's :class:`EpisodeTable` (``()`` when not needed).
      gamma: the learner's own discount factor (static).
      needs_steps: whether ``fit`` reads ``dataset.steps`` (static). When False the control block
        keeps no step buffer at all (capacity 0), only the episode table.
      name: a short human-readable name.
      act_mean: ``act_mean(state, obs) -> action``; the policy at its mean, for deterministic
        evaluation (the mean action of a stochastic policy; the mean theta of a parameter
        distribution; the greedy action of a value-based learner). ``None``: not offered.
      learned: ``learned(state) -> pytree``; the learned parameters in the state (the policy
        parameters, the distribution's rho, the Q weights), as :func:`learned_params` returns them.
    """

    init: Callable[[Array], PyTree]
    episode_start: Callable[[PyTree, Array], PyTree]
    act: Callable[[PyTree, Array, Array], Array]
    fit: Callable[[PyTree, Dataset], PyTree]
    episode_info: Callable[[PyTree], PyTree]
    gamma: float
    needs_steps: bool
    name: str = "learner"
    act_mean: Optional[Callable[[PyTree, Array], Array]] = None
    learned: Optional[Callable[[PyTree], PyTree]] = None


def learned_params(learner: Learner, state: PyTree) -> PyTree:
    """The learned parameters of ``learner`` in its ``state`` (the whole state when it does not say)."""
    return state if learner.learned is None else learner.learned(state)


def no_episode_start(state: PyTree, key: Array) -> PyTree:
    """``episode_start`` of learners that do nothing at episode start."""
    del key
    return state


def no_episode_info(state: PyTree) -> PyTree:
    """``episode_info`` of learners that need nothing per episode."""
    del state
    return ()


def valid_mask(n_valid: Array, capacity: int) -> Array:
    """Boolean ``[capacity]`` mask of the first ``n_valid`` rows."""
    return jnp.arange(capacity, dtype=index_dtype()) < n_valid


@jax.custom_jvp
def finite_ratio(num: Array, den: Array) -> Array:
    """num / den where that is finite, 0 elsewhere (a baseline over no samples), elementwise.

    The value is ``where(isfinite(num / den), num / den, 0)``, computed exactly so (XLA sees the
    same division, e.g. rewrites ``(a / n) / (c / n)`` as it always did). Its derivative is

      d(num / den) = (dnum - (num / den) dden) / den   where the ratio is finite, 0 elsewhere,

    by a custom JVP rule that divides by 1 where the ratio is not finite: the derivative of the
    discarded 0/0 would be NaN, and ``where`` passes NaN times zero on in reverse mode.
    """
    b = num / den
    return jnp.where(jnp.isfinite(b), b, 0.0)


@finite_ratio.defjvp
def _finite_ratio_jvp(primals, tangents):
    num, den = primals
    dnum, dden = tangents
    b = num / den
    ok = jnp.isfinite(b)
    b = jnp.where(ok, b, 0.0)
    return b, jnp.where(ok, (dnum - b * dden) / jnp.where(ok, den, 1.0), 0.0)


def compute_dataset(dataset: Dataset) -> Dataset:
    """``dataset`` with every floating field (``steps.s, a, r, s_next``, ``episodes.J`` and
    ``info``) cast to the compute dtype, what a ``fit`` computes from (booleans, counters and
    discrete actions unchanged). ``steps.packed`` keeps the dtype it is stored in (a cast of a
    batch's buffer would copy it): :func:`step_rows` casts the rows it reads."""
    packed = dataset.steps.packed
    cast = cast_floats(dataset._replace(steps=dataset.steps._replace(packed=None)), compute_dtype())
    return cast._replace(steps=cast.steps._replace(packed=packed))


def policy_params(params: PyTree) -> PyTree:
    """The learner's parameters (floating leaves) as ``act`` evaluates the policy with them: in the
    compute dtype, the one ``fit`` recomputes the policy in, so a draw and its score agree (with
    ``"mixed"``, evaluating the policies in float32 instead left flat GPOMDP at the float32
    result)."""
    return cast_floats(params, compute_dtype())


def policy_obs(obs: Array) -> Array:
    """The observation given to ``act``, in the compute dtype (a non-floating one unchanged)."""
    return cast_floats(obs, compute_dtype())


def ascent_step(optimizer, params: PyTree, opt_state, g: PyTree):
    """One optax step *up* the ascent direction ``g``: optax minimises, so it is fed ``-g``.

    Returns ``(params + updates, opt_state)`` with ``updates, opt_state =
    optimizer.update(-g, opt_state, params)``.
    """
    import optax

    neg_g = jax.tree_util.tree_map(lambda x: -x, g)
    updates, opt_state = optimizer.update(neg_g, opt_state, params)
    return optax.apply_updates(params, updates), opt_state
