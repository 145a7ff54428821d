"""The row walk of GPOMDP (``gpomdp(..., row_walk=True)``, :func:`gpomdp_gradient_rows`) and the
packed step rows it reads (:func:`hrljax.learners.base.step_rows`)."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax.learners import StepBuffer, gpomdp, gpomdp_gradient
from hrljax.learners.base import pack_step, step_rows, unpack_steps
from hrljax.learners.gpomdp import gpomdp_gradient_chunked, gpomdp_gradient_rows
from hrljax.policies import diag_gaussian

from test_gpomdp import CASES, GAMMA, _np_gradient
from test_gpomdp import _dataset as _gpomdp_dataset
from test_reinforce import E_CAP, PHI, STD0, W0, _dataset


def _score(policy):
    from jax.flatten_util import ravel_pytree

    flat, unravel = ravel_pytree(policy.init())
    return lambda s, a: jax.grad(lambda p: policy.log_prob(unravel(p), s, a))(flat)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("aliasing", [False, True])
def test_row_walk_fit_matches_numpy(case, aliasing, precision):
    """One sgd(1) step of the row walk is the numpy reference's gradient (float64: within 1e-10)."""
    feats, phi_fn, W, std = CASES[case]
    da = W.shape[0]
    learner = gpomdp(diag_gaussian(feats, W, std), optax.sgd(1.0), GAMMA, aliasing=aliasing, row_walk=True)
    state = learner.init(jax.random.PRNGKey(0))
    new = jax.jit(learner.fit)(state, _gpomdp_dataset(da, precision.real, precision.index))
    assert new.params.W.dtype == precision.compute
    gW, gs = _np_gradient(phi_fn, W, std, da, aliasing)
    got = np.concatenate([(np.asarray(new.params.W, np.float64) - W).ravel(), np.asarray(new.params.std) - std])
    want = np.concatenate([gW.ravel(), gs])
    tol = 1e-5 if precision.name == "float32" else 1e-10
    assert np.linalg.norm(got - want) <= tol * np.linalg.norm(want)


def test_row_walk_equals_full_gradient():
    """Garbage rows, and a baseline table shorter than an episode (rows past it use the last
    entry): the row walk is :func:`gpomdp_gradient` over the full score matrix, and the chunked
    passes' value; with a trailing partial episode (in the baseline, not in the gradient) the
    chunked passes' value."""
    data = _dataset()
    score = _score(diag_gaussian(PHI, W0, STD0))

    @jax.jit
    def both(data):
        scores = jax.vmap(score)(data.steps.s, data.steps.a)
        out = []
        for aliasing in (False, True):
            full = gpomdp_gradient(scores, data.steps.r, data.steps.last, data.n_steps, GAMMA, aliasing)
            got = [gpomdp_gradient_rows(score, data.steps, data.n_steps, E_CAP, GAMMA, aliasing, m) for m in (None, 2)]
            chunked = [gpomdp_gradient_chunked(score, data.steps, data.n_steps, E_CAP, GAMMA, aliasing, m, 4)
                       for m in (None, 2)]
            out.append((full, got, chunked))
        return out

    for full, got, chunked in both(data):
        assert np.all(np.isfinite(full)) and np.any(full != 0)
        np.testing.assert_allclose(got[0], full, rtol=2e-5, atol=1e-6)
        for g, c in zip(got, chunked):
            np.testing.assert_allclose(g, c, rtol=2e-5, atol=1e-6)
    partial = data._replace(n_steps=jnp.asarray(7, data.n_steps.dtype))  # the 4th episode cut after 1 row
    for _, got, chunked in both(partial):
        for g, c in zip(got, chunked):
            assert np.any(np.asarray(g) != 0)
            np.testing.assert_allclose(g, c, rtol=2e-5, atol=1e-6)


def test_row_walk_refuses_chunk_settings():
    policy = diag_gaussian(PHI, W0, STD0)
    for kw in ({"chunk": 4}, {"static_chunks": True}):
        with pytest.raises(ValueError, match="row_walk"):
            gpomdp(policy, optax.sgd(1.0), GAMMA, row_walk=True, **kw)


def test_step_rows_reads_packed_rows_exactly():
    """A chunk sliced out of the packed rows is the chunk of the unpacked fields, bit for bit."""
    rng = np.random.default_rng(0)
    n, ds = 9, 3
    s, s2 = rng.normal(size=(n, ds)).astype(np.float32), rng.normal(size=(n, ds)).astype(np.float32)
    a, r = rng.normal(size=(n, 2)).astype(np.float32), rng.normal(size=n).astype(np.float32)
    absorbing, last = rng.random(n) < 0.3, rng.random(n) < 0.5
    rows = jax.vmap(pack_step)(s, a, r, s2, absorbing, last)
    full = unpack_steps(rows, ds, (2,), jnp.float32)
    packed = full._replace(packed=rows)
    for field, want in zip(StepBuffer._fields, (s, a, r, s2, absorbing, last)):
        np.testing.assert_array_equal(getattr(full, field), want)
    for start in (0, 4, 6):
        a_chunk, b_chunk = step_rows(packed, jnp.asarray(start), 3), step_rows(full, jnp.asarray(start), 3)
        assert a_chunk.packed is None and b_chunk.packed is None
        for x, y in zip(a_chunk[:6], b_chunk[:6]):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)
