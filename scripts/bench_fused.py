"""Hand-written fused evaluation of the thesis's two-level H-PGPE agent -- the "speed limit".

One JAX program, no hrljax framework code (only ``hrljax.envs.ship_steering``), that runs the
*evaluation* of the small-domain H-PGPE hierarchy (spec §6, §11.2; T-code nautical convention)
for ``n_lanes`` independent experiments in lock-step: a ``lax.while_loop`` over batched env
steps, a vmapped per-lane step inside, finished lanes masked. It is the baseline the compiled
block diagram is measured against, so it does all the work the outputs depend on and nothing
else:

* high level: reference point ``p ~ N(mu_H, diag(sigma_H^2))``, ``mu_H = (75, 75)``,
  ``sigma_H = (40, 40)``, drawn at the env-episode start and at the start of every further
  low-level episode;
* low level (PGPE, deterministic control policy): gain ``K ~ N(0, (1e-3)^2)`` drawn per
  low-level episode, action ``a = -|K| * dtheta`` (clipped by the env);
* f1: ``beta = wrap(atan2(py - y, px - x))``, ``theta_m = wrap(pi/2 - theta)``,
  ``dtheta = wrap(beta - theta_m)``;
* timing (spec §6): a low-level episode records 100 transitions; on the 100th it still draws the
  "orphan" action with the same ``K``; on the next cycle (one-cycle alarm delay) the high level
  draws a new ``p``, the low level a new ``K`` and restarts its counter -- every high-level
  decision spans 101 env steps. At env-last nothing is drawn; the lane resets (new episode)
  until it has completed ``n_episodes`` episodes;
* metrics per lane: ``J`` = mean over its episodes of ``sum_t 0.99^t r_t``, ``L`` = mean
  episode length. f2 (the low-level reward) and the reward accumulator do not affect ``J``/``L``
  in evaluation and are not computed.

Randomness: lane ``i`` starts from ``fold_in(PRNGKey(seed), i)``; its key is split once per
step, ``(key, k_draw) = split(key)``, and the cycle's (p, K) candidates are
``normal(k_draw, (3,))`` -- used only on cycles that draw (an env-episode start after an
env-last, or the cycle after a low-level episode's orphan action). The very first episode start
draws ``normal(split(fold_in(...))[1], (3,))``.

How it is made fast (all of it measured on the 2-core CPU; ``reference_eval`` is the
straightforward version -- per-step ``jax.random.split``/``normal``, env outcome consumed in the
same iteration -- which gives bit-identical results and runs ~1.5-1.8x slower at 100 lanes):

1. **Threefry unrolled.** On CPU ``jax.random`` lowers the threefry hash as a 5-trip rolled
   ``while`` loop (one per ``split`` and per ``normal``), i.e. several tiny kernels per call.
   ``_threefry2x32`` is the same hash written out in ``jnp`` ops (bit-identical to
   ``jax.random.split`` / ``jax.random.normal``, checked by ``--check``), fused into one kernel.
2. **Software pipelining through the loop carry.** XLA:CPU fuses element-wise producers into
   every consumer and *recomputes* them there (``optimization_barrier`` is stripped on CPU), so
   a value such as the env's ``absorbing`` flag, which feeds every masked field, would be
   recomputed -- three Euler sub-steps, sines, gate test -- a dozen times per step (the env's
   own sub-step ``fori_loop`` already bounds this inside the env). A loop carry is the one place
   XLA must materialise a value, so every expensive stage's result is carried and consumed one
   iteration later: the env outcome of the current action
   ``(obs, r, absorbing)``; the random stream as a 4-stage pipeline
   (key split -> hash -> normal transform -> use). The order of operations within a lane and
   the random numbers used are exactly those of the straightforward version.
3. Finished lanes are masked with one ``where`` per (small) field; one env step per loop
   iteration, so that consecutive steps are separated by a carry too.

Run ``python scripts/bench_fused.py [--lanes N] [--episodes E] [--devices D] [--check]``. With
``--devices 2`` the lanes are split over two XLA host devices with ``shard_map`` (each device
runs its own while loop over its lanes); ``XLA_FLAGS`` must be set before JAX is imported,
which ``main()`` does when run as a script.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from typing import NamedTuple


def _early_device_flag() -> None:
    """Ask XLA for N host devices (``--devices N``, default 1) before JAX is imported."""
    if "jax" in sys.modules or __name__ != "__main__":
        return
    n = 1
    for i, arg in enumerate(sys.argv):
        if arg == "--devices" and i + 1 < len(sys.argv):
            n = int(sys.argv[i + 1])
        elif arg.startswith("--devices="):
            n = int(arg.split("=", 1)[1])
    flags = os.environ.get("XLA_FLAGS", "")
    if n > 1 and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


_early_device_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import lax  # noqa: E402

if __name__ == "__main__" and __package__ is None:  # allow `python scripts/bench_fused.py`
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hrljax.envs.ship_steering import ShipState, ship_steering, wrap_angle  # noqa: E402

# Thesis small-domain H-PGPE, evaluation mode (spec §11.2).
MU_H = (75.0, 75.0)
SIGMA_H = (40.0, 40.0)
SIGMA_L = 1e-3  # std of the low-level gain distribution (mean 0)
H_LOW = 100  # low-level horizon (transitions per low-level episode)
GAMMA = 0.99

ENV = ship_steering("small", "nautical", clip_position=False, hard=True, n_steps_action=3)
HORIZON = ENV.horizon


# ------------------------------------------------------------------------------------------
# Threefry-2x32, unrolled (bit-identical to jax.random's threefry2x32 implementation).
# ------------------------------------------------------------------------------------------
def _rotl(x, r):
    return (x << np.uint32(r)) | (x >> np.uint32(32 - r))


def _threefry2x32(k1, k2, x1, x2):
    rotations = ((13, 15, 26, 6), (17, 29, 16, 24))
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(0x1BD11BDA))
    x1 = x1 + ks[0]
    x2 = x2 + ks[1]
    for i in range(5):
        for rot in rotations[i % 2]:
            x1 = x1 + x2
            x2 = _rotl(x2, rot)
            x2 = x1 ^ x2
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


def _split2(key):
    """``jax.random.split(key)`` (2 keys) for a raw uint32[2] threefry key."""
    if jax.config.jax_threefry_partitionable:
        b1, b2 = _threefry2x32(key[0], key[1], jnp.zeros(2, jnp.uint32),
                               jnp.arange(2, dtype=jnp.uint32))
        return jnp.stack([b1, b2], axis=1)
    b1, b2 = _threefry2x32(key[0], key[1], jnp.array([0, 1], jnp.uint32),
                           jnp.array([2, 3], jnp.uint32))
    return jnp.concatenate([b1, b2]).reshape(2, 2)


def _bits3(key):
    """``jax.random.bits(key, (3,), uint32)`` for a raw threefry key."""
    if jax.config.jax_threefry_partitionable:
        b1, b2 = _threefry2x32(key[0], key[1], jnp.zeros(3, jnp.uint32),
                               jnp.arange(3, dtype=jnp.uint32))
        return b1 ^ b2
    b1, b2 = _threefry2x32(key[0], key[1], jnp.array([0, 1], jnp.uint32),
                           jnp.array([2, 0], jnp.uint32))
    return jnp.concatenate([b1, b2])[:3]


def _bits_to_normal(bits):
    """float32 standard normals from uint32 bits, exactly as ``jax.random.normal``."""
    fbits = (bits >> np.uint32(32 - 23)) | np.uint32(0x3F800000)
    f = lax.bitcast_convert_type(fbits, jnp.float32) - np.float32(1.0)
    lo = np.nextafter(np.float32(-1.0), np.float32(0.0))
    u = jnp.maximum(lo, f * (np.float32(1.0) - lo) + lo)
    return np.float32(np.sqrt(2)) * lax.erf_inv(u)


# ------------------------------------------------------------------------------------------
# The agent's pieces.
# ------------------------------------------------------------------------------------------
def _f1(p, pos):
    """Angle error between the bearing to the reference and the (nautical) heading."""
    beta = wrap_angle(jnp.arctan2(p[1] - pos[1], p[0] - pos[0]))
    theta_m = wrap_angle(jnp.pi / 2 - pos[2])
    return wrap_angle(beta - theta_m)


def _candidates(z):
    """High-level reference point and low-level gain from 3 standard normals."""
    p = jnp.asarray(MU_H, jnp.float32) + jnp.asarray(SIGMA_H, jnp.float32) * z[:2]
    return p, SIGMA_L * z[2]


# ------------------------------------------------------------------------------------------
# Fused (pipelined) lane.
# ------------------------------------------------------------------------------------------
class Lane(NamedTuple):
    # random-stream pipeline for cycle n (the cycle this iteration processes):
    key: jax.Array  # key_{n+2}                     (uint32 [2])
    kd: jax.Array  # k_draw_{n+2}                   (uint32 [2])
    bits: jax.Array  # bits(k_draw_{n+1})           (uint32 [3])
    z: jax.Array  # normal(k_draw_n)                (float32 [3])
    # agent / episode state before cycle n
    pos: jax.Array  # ship state s_{n-1} [4]
    p: jax.Array  # current reference point [2]
    k: jax.Array  # current low-level gain
    c: jax.Array  # low-level cycles since its reset (int32)
    t: jax.Array  # env steps in the current episode (int32)
    g: jax.Array  # discounted return so far
    disc: jax.Array  # gamma^t
    ep: jax.Array  # completed episodes (int32)
    j_sum: jax.Array  # sum of completed episodes' discounted returns
    l_sum: jax.Array  # sum of completed episodes' lengths (int32)
    done: jax.Array  # lane has completed its episodes (bool)
    # env outcome of executing the current action in pos (computed one iteration ahead)
    obs: jax.Array
    r: jax.Array
    ab: jax.Array


def _lane_init(key, params):
    key, k0 = jax.random.split(key)  # episode-start draw
    pos, _ = ENV.reset(k0, params)
    p, k = _candidates(jax.random.normal(k0, (3,), jnp.float32))
    a = -jnp.abs(k) * _f1(p, pos)
    obs, _, r, ab = ENV.step(k0, ShipState(pos), a[None], params)
    key1, kd1 = jax.random.split(key)  # cycle 1
    key2, kd2 = jax.random.split(key1)  # cycle 2
    key3, kd3 = jax.random.split(key2)  # cycle 3
    z1 = jax.random.normal(kd1, (3,), jnp.float32)
    bits2 = jax.random.bits(kd2, (3,), jnp.uint32)
    zi, zf = jnp.int32(0), jnp.float32(0.0)
    return Lane(key3, kd3, bits2, z1, pos, p, k, zi, zi, zf, jnp.float32(1.0), zi, zf, zi,
                jnp.bool_(False), obs, r, ab)


def _make_lane_step(n_episodes, params):
    def lane_step(ln: Lane) -> Lane:
        # random-stream pipeline: every stage reads only carried values
        keys = _split2(ln.key)
        bits_next = _bits3(ln.kd)
        z_next = _bits_to_normal(ln.bits)
        # cycle n: the env has executed the action (outcome carried in obs, r, ab)
        t = ln.t + 1
        g = ln.g + ln.disc * ln.r
        last = ln.ab | (t >= HORIZON)
        ep = ln.ep + last.astype(jnp.int32)
        j_sum = ln.j_sum + jnp.where(last, g, 0.0)
        l_sum = ln.l_sum + jnp.where(last, t, 0)
        done = ep >= n_episodes
        pos0, _ = ENV.reset(keys[1], params)  # new episode (small domain: fixed start)
        pos = jnp.where(last, pos0, ln.obs)
        # low counter; after the orphan action (c == H_LOW + 1) the high level draws a new
        # reference and the low level a new gain; at env-last the new episode draws both.
        c = ln.c + 1
        redraw = last | (c > H_LOW)
        p_new, k_new = _candidates(ln.z)
        p = jnp.where(redraw, p_new, ln.p)
        k = jnp.where(redraw, k_new, ln.k)
        c = jnp.where(redraw, 0, c)
        a = -jnp.abs(k) * _f1(p, pos)
        # outcome of the next cycle's env step, carried
        obs, _, r, ab = ENV.step(keys[1], ShipState(pos), a[None], params)
        new = Lane(
            key=keys[0], kd=keys[1], bits=bits_next, z=z_next,
            pos=pos, p=p, k=k, c=c,
            t=jnp.where(last, 0, t), g=jnp.where(last, 0.0, g),
            disc=jnp.where(last, 1.0, ln.disc * GAMMA),
            ep=ep, j_sum=j_sum, l_sum=l_sum, done=done, obs=obs, r=r, ab=ab,
        )
        # finished lanes do not step
        return jax.tree_util.tree_map(lambda n, o: jnp.where(ln.done, o, n), new, ln)

    return lane_step


# ------------------------------------------------------------------------------------------
# Straightforward version (reference for --check; same random numbers, same results).
# ------------------------------------------------------------------------------------------
class _RefLane(NamedTuple):
    key: jax.Array
    pos: jax.Array
    p: jax.Array
    k: jax.Array
    a: jax.Array
    c: jax.Array
    t: jax.Array
    g: jax.Array
    disc: jax.Array
    ep: jax.Array
    j_sum: jax.Array
    l_sum: jax.Array
    done: jax.Array


def _ref_lane_init(key, params):
    key, k0 = jax.random.split(key)
    pos, _ = ENV.reset(k0, params)
    p, k = _candidates(jax.random.normal(k0, (3,), jnp.float32))
    a = -jnp.abs(k) * _f1(p, pos)
    zi, zf = jnp.int32(0), jnp.float32(0.0)
    return _RefLane(key, pos, p, k, a, zi, zi, zf, jnp.float32(1.0), zi, zf, zi,
                    jnp.bool_(False))


def _make_ref_lane_step(n_episodes, params):
    def lane_step(ln: _RefLane) -> _RefLane:
        key, k_draw = jax.random.split(ln.key)
        obs, _, r, absorbing = ENV.step(k_draw, ShipState(ln.pos), ln.a[None], params)
        t = ln.t + 1
        g = ln.g + ln.disc * r
        last = absorbing | (t >= HORIZON)
        ep = ln.ep + last.astype(jnp.int32)
        j_sum = ln.j_sum + jnp.where(last, g, 0.0)
        l_sum = ln.l_sum + jnp.where(last, t, 0)
        pos0, _ = ENV.reset(k_draw, params)
        pos = jnp.where(last, pos0, obs)
        c = ln.c + 1
        redraw = last | (c > H_LOW)
        p_new, k_new = _candidates(jax.random.normal(k_draw, (3,), jnp.float32))
        p = jnp.where(redraw, p_new, ln.p)
        k = jnp.where(redraw, k_new, ln.k)
        c = jnp.where(redraw, 0, c)
        a = -jnp.abs(k) * _f1(p, pos)
        new = _RefLane(key, pos, p, k, a, c, jnp.where(last, 0, t), jnp.where(last, 0.0, g),
                       jnp.where(last, 1.0, ln.disc * GAMMA), ep, j_sum, l_sum,
                       ep >= n_episodes)
        return jax.tree_util.tree_map(lambda n, o: jnp.where(ln.done, o, n), new, ln)

    return lane_step


# ------------------------------------------------------------------------------------------
def _make_eval(lane_init, make_lane_step, n_lanes, n_episodes, n_devices):
    params = ENV.default_params
    lane_step = jax.vmap(make_lane_step(n_episodes, params))

    def run_lanes(lanes):
        return lax.while_loop(lambda ls: ~jnp.all(ls.done), lane_step, lanes)

    if n_devices > 1:
        from jax.sharding import Mesh, PartitionSpec as P

        try:
            from jax import shard_map
        except ImportError:  # older JAX
            from jax.experimental.shard_map import shard_map
        mesh = Mesh(np.array(jax.devices()[:n_devices]), ("lanes",))
        run_lanes = shard_map(run_lanes, mesh=mesh, in_specs=P("lanes"), out_specs=P("lanes"))

    def fused_eval(seed):
        base = jax.random.PRNGKey(seed)
        keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n_lanes))
        lanes = jax.vmap(lane_init, in_axes=(0, None))(keys, params)
        lanes = run_lanes(lanes)
        return lanes.j_sum / n_episodes, lanes.l_sum / n_episodes, lanes.l_sum

    return fused_eval


def make_fused_eval(n_lanes: int, n_episodes: int, n_devices: int = 1):
    """``f(seed) -> (J [n_lanes], L [n_lanes], steps [n_lanes])`` (not jitted)."""
    return _make_eval(_lane_init, _make_lane_step, n_lanes, n_episodes, n_devices)


def reference_eval(n_lanes: int, n_episodes: int, n_devices: int = 1):
    """The straightforward (unpipelined, ``jax.random``) version; same outputs, slower."""
    return _make_eval(_ref_lane_init, _make_ref_lane_step, n_lanes, n_episodes, n_devices)


def _time(fn, n_lanes, seed, min_time):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(jnp.int32(seed)).compile()
    compile_s = time.perf_counter() - t0
    run_s, lane_steps, n_runs, first = 0.0, 0, 0, None
    while run_s < min_time or n_runs == 0:
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(jnp.int32(seed + n_runs)))
        run_s += time.perf_counter() - t0
        j, l_mean, l_sum = (np.asarray(x) for x in out)
        lane_steps += int(l_sum.astype(np.int64).sum())
        if first is None:
            first = (j, l_mean)
        n_runs += 1
    return dict(lane_steps=lane_steps, compile_s=compile_s, run_s=run_s, J=first[0],
                L=first[1], n_runs=n_runs)


def run_fused_eval(n_lanes: int = 100, n_episodes: int = 20, seed: int = 0, *,
                   n_devices: int = 1, min_time: float = 2.0, reference: bool = False) -> dict:
    """Compile and time the fused evaluation.

    Compile time is measured separately (``.lower().compile()``); then the compiled program is
    run with seeds ``seed, seed + 1, ...`` until at least ``min_time`` seconds of wall time have
    accumulated. ``lane_steps`` = env steps executed by running lanes, summed over lanes and
    runs; ``J``/``L`` are those of the first run (``seed``). ``n_devices > 1`` splits the lanes
    over that many host devices (needs ``--xla_force_host_platform_device_count``).
    ``reference=True`` times the straightforward version instead.
    """
    n_devices = max(1, min(n_devices, jax.device_count()))
    while n_lanes % n_devices:
        n_devices -= 1
    make = reference_eval if reference else make_fused_eval
    res = _time(make(n_lanes, n_episodes, n_devices), n_lanes, seed, min_time)
    res.update(n_devices=n_devices)
    return res


def check(n_lanes: int = 16, n_episodes: int = 3, seed: int = 0) -> None:
    """Assert the fused version equals the straightforward one (and the RNG equals jax's)."""
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(64))
    assert bool(jnp.all(jax.vmap(_split2)(keys) == jax.vmap(jax.random.split)(keys)))
    assert bool(jnp.all(jax.vmap(_bits3)(keys)
                        == jax.vmap(lambda k: jax.random.bits(k, (3,), jnp.uint32))(keys)))
    z_ref = jax.vmap(lambda k: jax.random.normal(k, (3,), jnp.float32))(keys)
    assert bool(jnp.all(jax.jit(jax.vmap(lambda k: _bits_to_normal(_bits3(k))))(keys) == z_ref))
    fused = jax.jit(make_fused_eval(n_lanes, n_episodes))(seed)
    ref = jax.jit(reference_eval(n_lanes, n_episodes))(seed)
    for a, b in zip(fused, ref):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lanes", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", type=int, default=1,
                    help="host devices to split the lanes over (shard_map)")
    ap.add_argument("--min-time", type=float, default=2.0)
    ap.add_argument("--reference", action="store_true",
                    help="time the straightforward version instead")
    ap.add_argument("--check", action="store_true",
                    help="first check the fused version against the straightforward one")
    args = ap.parse_args(argv)
    if args.check:
        check()
        print("check: fused == reference (J, L, steps bit-identical); RNG == jax.random")
    res = run_fused_eval(args.lanes, args.episodes, args.seed, n_devices=args.devices,
                         min_time=args.min_time, reference=args.reference)
    rate = res["lane_steps"] / res["run_s"]
    j = res["J"]
    kind = "reference" if args.reference else "fused"
    print(f"{kind} H-PGPE eval: lanes={args.lanes} episodes={args.episodes} "
          f"devices={res['n_devices']}")
    print(f"compile {res['compile_s']:.2f} s; {res['n_runs']} runs, {res['lane_steps']} lane "
          f"steps in {res['run_s']:.2f} s")
    print(f"lane_steps/s: {rate:,.0f}")
    print(f"J: mean {j.mean():.3f}, min {j.min():.3f}, max {j.max():.3f}; "
          f"L mean {res['L'].mean():.1f}; lanes with a success: "
          f"{int((j > -99.9).sum())}/{len(j)}")


if __name__ == "__main__":
    main()
