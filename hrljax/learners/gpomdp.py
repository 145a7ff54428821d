"""GPOMDP policy gradient with the per-step, per-component variance-minimising baseline.

Baxter & Bartlett (2001). Step-based: reads ``dataset.steps``.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from hrljax.learners.base import (
    ascent_step,
    Array,
    Dataset,
    Learner,
    PyTree,
    compute_dataset,
    finite_ratio,
    no_episode_info,
    no_episode_start,
    policy_obs,
    policy_params,
    step_rows,
    valid_mask,
)
from hrljax.policies import Policy
from hrljax.precision import compute_dtype, index_dtype, real_dtype
from hrljax.rows import add_rows


def policy_gradient(policy: Policy, optimizer: optax.GradientTransformation, fit, gamma: float,
                    name: str) -> Learner:
    """The shell shared by step-based policy-gradient learners (GPOMDP, REINFORCE, eNAC).

    State :class:`GPOMDPState` ``(params, opt_state)``; ``act`` samples the policy (its
    parameters and the observation in the compute dtype, the action returned in the real dtype),
    ``act_mean`` returns its mean; the learned parameters are ``params``;
    nothing happens at episode start; ``fit(state, dataset)`` is the learner's (it reads the step
    buffer; the wrapper casts the dataset to the compute dtype first).
    """

    def init(key: Array) -> GPOMDPState:
        del key
        params = policy.init()
        return GPOMDPState(params, optimizer.init(params))

    def act(state: GPOMDPState, obs: Array, key: Array) -> Array:
        return policy.sample(policy_params(state.params), policy_obs(obs), key).astype(real_dtype())

    def act_mean(state: GPOMDPState, obs: Array) -> Array:
        return policy.mean(policy_params(state.params), policy_obs(obs)).astype(real_dtype())

    def fit_compute(state: GPOMDPState, dataset: Dataset) -> GPOMDPState:
        return fit(state, compute_dataset(dataset))

    return Learner(init=init, episode_start=no_episode_start, act=act, fit=fit_compute, episode_info=no_episode_info,
                   gamma=float(gamma), needs_steps=True, name=name, act_mean=act_mean, learned=lambda s: s.params)


class GPOMDPState(NamedTuple):
    """Learner state of :func:`gpomdp`: policy parameters and optimiser state."""

    params: PyTree
    opt_state: optax.OptState


def _segmented_cumsum(x: Array, start: Array) -> Array:
    """Inclusive cumulative sum along axis 0 restarting at rows where ``start`` is True."""

    def combine(a, b):
        fa, va = a
        fb, vb = b
        fb_ = fb.reshape(fb.shape + (1,) * (vb.ndim - fb.ndim))
        return fa | fb, jnp.where(fb_, vb, va + vb)

    return jax.lax.associative_scan(combine, (start, x))[1]


def episode_indices(last: Array, n_steps: Array):
    """Episode index, step-in-episode index and completeness of every row of a step buffer.

    Args:
      last: ``[C]`` bool own-episode-end flags.
      n_steps: number of valid rows.

    Returns:
      ``(valid [C] bool, ep [C], t [C], start [C] bool, complete [C] bool, n_complete)``
      (integers in the index dtype): ``ep`` = number of episode ends strictly before the row,
      ``t`` = rows since the episode's first row, ``complete`` = the row belongs to an episode
      that ends (``last=True``) within the valid rows.
    """
    ix = index_dtype()
    capacity = last.shape[0]
    rows = jnp.arange(capacity, dtype=ix)
    valid = valid_mask(n_steps, capacity)
    last = jnp.asarray(last, bool) & valid
    last_i = last.astype(ix)
    ep = jnp.cumsum(last_i, dtype=ix) - last_i
    start = jnp.concatenate([jnp.ones((1,), bool), last[:-1]])
    first_row = jax.lax.cummax(jnp.where(start, rows, 0))
    t = rows - first_row
    n_complete = jnp.sum(last_i, dtype=ix)
    complete = valid & (ep < n_complete)
    return valid, ep, t, start, complete, n_complete


def gpomdp_gradient(scores: Array, r: Array, last: Array, n_steps: Array, gamma: float,
                    aliasing: bool = False) -> Array:
    """GPOMDP ascent direction g from per-row scores.

    With psi_{i,t} = sum_{k<=t} grad log pi(a_{i,k}|s_{i,k}) and rho_{i,t} = gamma^t r_{i,t}:

      b_t = sum_i rho_{i,t} psi_{i,t}^2 / sum_i psi_{i,t}^2   (per component; non-finite -> 0)
      g   = 1/N sum_i sum_t (rho_{i,t} - b_t) psi_{i,t}             (aliasing=False, textbook)
      g   = 1/N sum_i sum_t (rho_{i,t} - b_t) psi_{i,T_i-1}         (aliasing=True, M-2018)

    N = number of complete episodes (g = 0 when N = 0). As in M-2018, b_t sums over all valid
    rows (a trailing incomplete episode enters the baseline), the gradient only over complete
    episodes.

    Args:
      scores: ``[C, P]`` per-row score vectors (invalid rows arbitrary).
      r: ``[C]`` rewards; last: ``[C]`` own-episode-end flags; n_steps: valid rows.
      gamma: discount; aliasing: use the M-2018 full-episode score for every step.

    Computed in the compute dtype of the precision policy.
    """
    cd = compute_dtype()
    capacity = scores.shape[0]
    valid, ep, t, start, complete, n_complete = episode_indices(last, n_steps)
    scores = jnp.where(valid[:, None], jnp.asarray(scores, cd), 0.0)
    psi = _segmented_cumsum(scores, start)  # [C, P]
    disc = jnp.power(jnp.asarray(gamma, cd), t.astype(cd))
    rho = jnp.where(valid, disc * jnp.asarray(r, cd), 0.0)  # [C]
    psi2 = jnp.square(psi)
    num = jax.ops.segment_sum(rho[:, None] * psi2, t, num_segments=capacity)
    den = jax.ops.segment_sum(psi2, t, num_segments=capacity)
    b = finite_ratio(num, den)  # [C, P] indexed by t
    if aliasing:
        is_end = (jnp.asarray(last, bool) & valid)[:, None]
        psi_end = jax.ops.segment_sum(jnp.where(is_end, psi, 0.0), ep, num_segments=capacity)
        psi_used = psi_end[ep]
    else:
        psi_used = psi
    terms = jnp.where(complete[:, None], (rho[:, None] - b[t]) * psi_used, 0.0)
    return jnp.sum(terms, axis=0) / jnp.maximum(n_complete, 1).astype(cd)


#: Rows of the step buffer processed at once by :func:`gpomdp_gradient_chunked`.
def default_chunk(capacity: int) -> int:
    """Rows per chunk of a fit over a ``capacity``-row buffer: all of it up to 1024 rows (one
    pass; e.g. a low level's 10 x 100 rows, always full), else 1/16 of it within [256, 4096].

    A fit costs its valid rows rounded up to a chunk plus a fixed cost per chunk: small chunks
    waste little when a big buffer is mostly empty (a high level's 2000 rows hold ~100), large
    ones vectorise better (the flat GPOMDP's 200 000 rows).
    """
    if capacity <= 1024:
        return max(1, int(capacity))
    return int(min(4096, max(256, capacity // 16)))



def _gradient_sizes(steps, score_fn, max_episode_steps, n_episodes) -> tuple:
    """``(capacity, P, T, E)``: the buffer's rows, the score's length, the steps an episode may
    last and the episodes a gradient averages over (at least one)."""
    capacity = steps.r.shape[0]
    P = jax.eval_shape(score_fn, jax.ShapeDtypeStruct(steps.s.shape[1:], steps.s.dtype),
                       jax.ShapeDtypeStruct(steps.a.shape[1:], steps.a.dtype)).shape[0]
    T = capacity if max_episode_steps is None else max(1, min(int(max_episode_steps), capacity))
    return capacity, P, T, max(1, int(n_episodes))


def gpomdp_gradient_chunked(score_fn, steps, n_steps: Array, n_episodes: int, gamma: float,
                            aliasing: bool = False, max_episode_steps: Optional[int] = None,
                            chunk: Optional[int] = None, static_chunks: bool = False) -> Array:
    """:func:`gpomdp_gradient` computed ``chunk`` rows at a time over the valid rows only.

    Same estimator and conventions (baseline over all valid rows, gradient over complete
    episodes, N = complete episodes), but everything per row -- the scores ``score_fn(s, a) ->
    [P]``, the episode bookkeeping (step index t, episode index, episode starts) and the
    discounted rewards -- is computed inside two ``fori_loop`` passes over ``ceil(n_steps /
    chunk)`` chunks, continuing from the previous chunk's last row (the score prefix psi, t and
    the episode count ride in the loop carry): pass 1 adds the baseline sums into the
    ``[T, P]`` tables (and, with ``aliasing``, each episode's full score) and counts the complete
    episodes, pass 2 accumulates the gradient. A fit over a ``n_episodes_per_fit * horizon``
    buffer (200 000 rows for the thesis's flat GPOMDP) thus costs what its valid rows cost, never
    ``O(capacity)``.

    Args:
      score_fn: ``score_fn(s, a) -> [P]`` flat score of one row.
      steps: the :class:`~hrljax.learners.base.StepBuffer`; n_steps: valid rows.
      n_episodes: static bound on the number of episodes in the buffer (the dataset's episode
        table capacity); used only with ``aliasing``.
      gamma, aliasing: as :func:`gpomdp_gradient`.
      max_episode_steps: static bound T on an own episode's length (the block's horizon); the
        baseline is a ``[T, P]`` table. Default: the buffer capacity (always safe).
      chunk: rows per iteration (default :func:`default_chunk` of the capacity).
      static_chunks: loop over all ``ceil(capacity / chunk)`` chunks, a trip count known when
        tracing, instead of the ``ceil(n_steps / chunk)`` that hold valid rows: chunks past the
        valid rows add nothing (every row of them is masked), so g is the same, but a fit then
        costs ``O(capacity)``. Reverse-mode autodiff (``jax.grad`` of a fit with a traced
        ``n_steps``, i.e. under ``jit`` or ``vmap``) needs it: JAX cannot transpose a loop whose
        trip count is traced. Forward mode (``jax.jvp``, ``jax.jacfwd``)
        works either way. With it, the step rows outside the valid ones are replaced by zeros
        before their scores are taken, so garbage there (NaN) cannot reach the gradient.

    Computed in the compute dtype of the precision policy (indices in its index dtype).
    """
    cd, ix = compute_dtype(), index_dtype()
    capacity, P, T, E = _gradient_sizes(steps, score_fn, max_episode_steps, n_episodes)
    if capacity == 0:
        return jnp.zeros((P,), cd)
    B = max(1, min(int(default_chunk(capacity) if chunk is None else chunk), capacity))
    n_steps = jnp.asarray(n_steps, ix)
    n_chunks = -(-capacity // B) if static_chunks else (n_steps + B - 1) // B
    j = jnp.arange(B, dtype=ix)
    zP = jnp.zeros((P,), cd)

    class Run(NamedTuple):  # what a chunk continues from the previous one (its last row)
        psi: Array  # [P] score prefix of the running episode
        last: Array  # bool: the previous row ended an episode (True before the first row)
        t: Array  # index dtype: step-in-episode index of the next row
        ep: Array  # index dtype: episode ends so far

    run0 = Run(zP, jnp.ones((), bool), jnp.zeros((), ix), jnp.zeros((), ix))

    def chunk_rows(k, run):
        """The chunk's rows: psi (0 outside ``take``), episode bookkeeping, and the next ``Run``.

        Only the ``B`` rows of the chunk are touched, so a fit costs what its valid rows cost.
        """
        first = k * B
        lo = jnp.minimum(first, capacity - B)  # the last chunk may overlap the previous one
        j0 = first - lo  # the chunk's first new row; rows before it were processed already
        rows = step_rows(steps, lo, B)
        take = (j >= j0) & (lo + j < n_steps)
        last = jnp.asarray(rows.last, bool) & take
        start = take & jnp.where(j == j0, run.last, jnp.concatenate([jnp.zeros((1,), bool), last[:-1]]))
        start_at = jax.lax.cummax(jnp.where(start, j, -1))
        t = jnp.where(start_at >= 0, j - start_at, run.t + j - j0)
        ends = last.astype(ix)
        ep = run.ep + jnp.cumsum(ends, dtype=ix) - ends  # episode ends strictly before the row
        s_rows, a_rows = rows.s, rows.a
        if static_chunks:  # zero cotangent times a NaN partial of a garbage row would be NaN
            s_rows, a_rows = (jnp.where(take.reshape((B,) + (1,) * (x.ndim - 1)), x, jnp.zeros((), x.dtype))
                              for x in (s_rows, a_rows))
        sc = jax.vmap(score_fn)(s_rows, a_rows).astype(cd)
        sc = jnp.where(take[:, None], sc, 0.0)
        psi = _segmented_cumsum(sc, start)
        cont = start_at < 0  # still in the episode carried from the previous chunk
        psi = psi + jnp.where(cont[:, None], run.psi[None, :], 0.0)
        psi = jnp.where(take[:, None], psi, 0.0)
        rho = jnp.where(take, jnp.power(jnp.asarray(gamma, cd), t.astype(cd))
                        * jnp.asarray(rows.r, cd), 0.0)
        nxt = Run(psi[-1], last[-1], t[-1] + 1, ep[-1] + ends[-1])
        return psi, take, last, t, ep, rho, nxt

    def pass1(k, carry):
        run, num, den, psi_end, n_complete = carry
        psi, take, last, t, ep, rho, run = chunk_rows(k, run)
        tt = jnp.where(take & (t < T), t, T)
        psi2 = jnp.square(psi)
        # adds into the carried tables (in place, hrljax.rows; index T or E = dropped): O(B P) a chunk
        num = add_rows(num, tt, rho[:, None] * psi2)
        den = add_rows(den, tt, psi2)
        if aliasing:
            ee = jnp.where(last & (ep < E), ep, E)
            psi_end = add_rows(psi_end, ee, psi)
        return run, num, den, psi_end, n_complete + jnp.sum(last.astype(ix), dtype=ix)

    zT = jnp.zeros((T, P), cd)
    psi_end0 = jnp.zeros((E, P), cd) if aliasing else ()
    _, num, den, psi_end, n_complete = jax.lax.fori_loop(
        0, n_chunks, pass1, (run0, zT, zT, psi_end0, jnp.zeros((), ix)))
    b = finite_ratio(num, den)  # [T, P] indexed by t

    def pass2(k, carry):
        run, g = carry
        psi, take, _, t, ep, rho, run = chunk_rows(k, run)
        used = take & (ep < n_complete)  # rows of complete episodes
        psi_used = psi_end[jnp.clip(ep, 0, E - 1)] if aliasing else psi
        bt = b[jnp.clip(t, 0, T - 1)]
        terms = jnp.where(used[:, None], (rho[:, None] - bt) * psi_used, 0.0)
        return run, g + jnp.sum(terms, axis=0)

    _, g = jax.lax.fori_loop(0, n_chunks, pass2, (run0, zP))
    return g / jnp.maximum(n_complete, 1).astype(cd)


def gpomdp_gradient_rows(score_fn, steps, n_steps: Array, n_episodes: int, gamma: float,
                         aliasing: bool = False, max_episode_steps: Optional[int] = None) -> Array:
    """:func:`gpomdp_gradient` by two walks over the valid rows, one row at a time.

    Same estimator and conventions as :func:`gpomdp_gradient_chunked` (baseline over all valid
    rows, gradient over complete episodes, N = complete episodes), with every sum taken row by
    row in the buffer's order, as a ``for`` loop over the rows would (and numpy's ``cumsum``):

      walk 1:  psi_t = psi_{t-1} + score_t (restarting at an episode's first row),
               num[t] += rho_t psi_t^2,  den[t] += psi_t^2,  psi_end[i] = psi at episode i's last row
      walk 2:  g += (rho_t - b_t) psi_used   over the rows of complete episodes,
               b_t = num[t] / den[t] (non-finite -> 0)

    A walk costs O(P) per valid row, with no per-chunk work: on a mostly empty buffer (the flat
    GPOMDP's 200 000 rows hold ~4 000) it is several times cheaper than the chunked passes, whose
    prefix sums take log(chunk) sweeps over every row of a chunk. It rounds like a sequential sum,
    so its last bits differ from :func:`gpomdp_gradient_chunked`'s (tree-shaped prefix sums).
    Reverse-mode autodiff through it is not possible (the walks' trip count is traced).

    Args: as :func:`gpomdp_gradient_chunked` (``steps`` is read one row at a time,
    :func:`~hrljax.learners.base.step_rows`).
    """
    cd, ix = compute_dtype(), index_dtype()
    capacity, P, T, E = _gradient_sizes(steps, score_fn, max_episode_steps, n_episodes)
    if capacity == 0:
        return jnp.zeros((P,), cd)
    n_steps = jnp.minimum(jnp.asarray(n_steps, ix), capacity)
    gamma_c = jnp.asarray(gamma, cd)

    class Walk(NamedTuple):  # where the walk is after a row
        psi: Array  # [P] score prefix of the running episode (0 before its first row)
        t: Array  # step-in-episode index of the next row
        ep: Array  # episode ends so far

    def visit(k, w: Walk):
        """Row ``k``: its psi, t, episode index, rho and last flag, and the walk after it."""
        row = step_rows(steps, k, 1)
        psi = w.psi + score_fn(row.s[0], row.a[0]).astype(cd)
        rho = jnp.power(gamma_c, w.t.astype(cd)) * jnp.asarray(row.r[0], cd)
        last = jnp.asarray(row.last[0], bool)
        nxt = Walk(jnp.where(last, 0.0, psi), jnp.where(last, 0, w.t + 1), w.ep + last.astype(ix))
        return psi, w.t, w.ep, rho, last, nxt

    walk0 = Walk(jnp.zeros((P,), cd), jnp.zeros((), ix), jnp.zeros((), ix))

    def walk1(k, carry):
        w, num, den, psi_end = carry
        psi, t, ep, rho, last, w = visit(k, w)
        tt = jnp.where(t < T, t, T)  # past the table: dropped
        psi2 = jnp.square(psi)
        num = add_rows(num, tt[None], (rho * psi2)[None])
        den = add_rows(den, tt[None], psi2[None])
        if aliasing:
            psi_end = add_rows(psi_end, jnp.where(last & (ep < E), ep, E)[None], psi[None])
        return w, num, den, psi_end

    zT = jnp.zeros((T, P), cd)
    psi_end0 = jnp.zeros((E, P), cd) if aliasing else ()
    w, num, den, psi_end = jax.lax.fori_loop(0, n_steps, walk1, (walk0, zT, zT, psi_end0))
    n_complete = w.ep

    def walk2(k, carry):
        w, g = carry
        psi, t, ep, rho, _, w = visit(k, w)
        tb = jnp.clip(t, 0, T - 1)
        b = finite_ratio(num[tb], den[tb])
        used = psi_end[jnp.clip(ep, 0, E - 1)] if aliasing else psi
        return w, g + jnp.where(ep < n_complete, (rho - b) * used, 0.0)

    _, g = jax.lax.fori_loop(0, n_steps, walk2, (walk0, jnp.zeros((P,), cd)))
    return g / jnp.maximum(n_complete, 1).astype(cd)


def gpomdp(policy: Policy, optimizer: optax.GradientTransformation, gamma: float,
           aliasing: bool = False, max_episode_steps: Optional[int] = None,
           chunk: Optional[int] = None, static_chunks: bool = False, row_walk: bool = False) -> Learner:
    """GPOMDP learner, step-based (``needs_steps=True``).

    State :class:`GPOMDPState` ``(params, opt_state)``; ``act`` samples ``policy``. ``fit``
    computes the scores grad_params log pi(a|s) of every valid row, the GPOMDP direction g of
    :func:`gpomdp_gradient` over the flattened parameter vector, and applies
    ``updates, opt = optimizer.update(-g, opt, params); params += updates`` (maximising).
    The fit computes g with :func:`gpomdp_gradient_chunked` (same value, bounded memory), or
    with ``row_walk`` by :func:`gpomdp_gradient_rows`.

    Args:
      policy: a differentiable :class:`~hrljax.policies.Policy`.
      optimizer: any optax transformation, e.g. :func:`~hrljax.learners.adaptive.adaptive_step`.
      gamma: the learner's own discount factor.
      aliasing: M-2018 estimator (full-episode score at every step), as in the thesis runs.
      max_episode_steps: bound on an own episode's length (the control block's horizon), the
        size of the baseline table; default the step-buffer capacity (always safe).
      chunk: step-buffer rows whose scores are computed at once (the fit visits only the
        valid rows, see :func:`gpomdp_gradient_chunked`; default :func:`default_chunk`).
      static_chunks: visit every chunk of the buffer, valid or not (a static trip count), so
        that ``jax.grad`` of ``fit`` works (see :func:`gpomdp_gradient_chunked`); same g, but a
        fit costs its whole capacity. For meta-gradients; the thesis runs leave it off.
      row_walk: compute g row by row (:func:`gpomdp_gradient_rows`): the same estimator, summed
        sequentially (last bits differ from the chunked passes), several times cheaper when a
        big buffer holds few valid rows (the flat agent's 40 x 5000 rows; measured 3 ms instead
        of 27-99 ms a fit). Not with ``chunk`` or ``static_chunks``.
    """
    gamma = float(gamma)
    if row_walk and (chunk is not None or static_chunks):
        raise ValueError("gpomdp: row_walk walks the valid rows one at a time; it takes no chunk and no "
                         f"static_chunks (got chunk={chunk!r}, static_chunks={static_chunks!r})")

    def fit(state: GPOMDPState, dataset: Dataset) -> GPOMDPState:
        steps = dataset.steps
        flat, unravel = ravel_pytree(state.params)

        def flat_score(s, a):
            return jax.grad(lambda p: policy.log_prob(unravel(p), s, a))(flat)

        if row_walk:
            g = gpomdp_gradient_rows(flat_score, steps, dataset.n_steps, dataset.episodes.J.shape[0], gamma,
                                     aliasing, max_episode_steps)
        else:
            g = gpomdp_gradient_chunked(flat_score, steps, dataset.n_steps, dataset.episodes.J.shape[0],
                                        gamma, aliasing, max_episode_steps, chunk, static_chunks)
        return GPOMDPState(*ascent_step(optimizer, state.params, state.opt_state, unravel(g)))

    return policy_gradient(policy, optimizer, fit, gamma, "GPOMDP-M2018" if aliasing else "GPOMDP")
