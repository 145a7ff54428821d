"""The experiments spread over devices: one contiguous block of lanes per device.

A run on ``D`` devices cuts its ``n`` lanes into ``D`` contiguous blocks (sizes as even as
possible, the first ones one lane larger) and gives each device the *same* single-device program
for its block, compiled for that device: the devices run side by side with no collective and no
waiting for each other between two sync points, each with its own per-lane schedule and its own
shrinking tail. Because an experiment's numbers do not depend on the lanes beside it
(:mod:`hrljax.engine.lanes`), a run on ``D`` devices gives the same numbers as on one, bit for bit.

(One ``shard_map`` program over all devices would compile once instead of ``D`` times, but XLA
optimises a partitioned program differently: e.g. a mean ``x / n`` stays a division there while
the single-device program multiplies by ``1 / n``, and fits round differently in the last bit.)

On CPU, several devices are *host devices* (``jax_num_cpu_devices``, set before JAX starts): one
per core. :func:`use_host_devices` asks for them.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, List, Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

DeviceSpec = Union[None, int, Sequence]
"""``None``: JAX's default device, uncommitted; an int ``D``: the first ``D`` local devices; or a
sequence of devices."""


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def use_host_devices(n: int) -> None:
    """Ask JAX for ``n`` CPU devices; call before JAX's first computation."""
    if n < 1:
        raise ValueError(f"devices must be >= 1, got {n}")
    jax.config.update("jax_num_cpu_devices", int(n))


def resolve_devices(spec: DeviceSpec) -> Optional[tuple]:
    """``spec`` as a tuple of devices, or ``None`` for the default device (nothing committed)."""
    if spec is None:
        return None
    if isinstance(spec, (int, np.integer)):
        local = jax.local_devices()
        if not 1 <= int(spec) <= len(local):
            hint = (" (CPU host devices are made before JAX starts: hrljax.engine.devices.use_host_devices, or "
                    "the command lines' --devices)" if local[0].platform == "cpu" else "")
            raise ValueError(f"devices: asked for {int(spec)}, this process has {len(local)} "
                             f"{local[0].platform} device(s){hint}")
        return tuple(local[:int(spec)])
    devices = tuple(spec)
    if not devices:
        raise ValueError("devices: an empty list of devices")
    if len({(d.platform, d.id) for d in devices}) != len(devices):
        raise ValueError(f"devices: a device appears twice in {list(devices)}")
    return devices


def lane_blocks(n: int, count: int) -> List[slice]:
    """``count`` contiguous blocks of ``range(n)``, sizes as even as possible (the first ones larger)."""
    if count > n:
        raise ValueError(f"devices: {count} devices for {n} experiment(s); use at most one device per experiment")
    size, extra = divmod(n, count)
    bounds = np.cumsum([0] + [size + (k < extra) for k in range(count)])
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def put(tree, device):
    """``tree`` committed to ``device`` (unchanged for ``None``, or when every leaf is there already:
    ``device_put`` costs ~20 us a leaf even then, and each device's thread calls this on every run)."""
    if device is None:
        return tree
    there = jax.sharding.SingleDeviceSharding(device)
    if all(isinstance(x, jax.Array) and x.sharding == there for x in jax.tree_util.tree_leaves(tree)):
        return tree
    return jax.device_put(tree, device)


LANES = "lanes"
"""The mesh axis of a tree of lanes joined from equal blocks on several devices."""


def split_lanes(tree, blocks: Sequence[slice], devices: Sequence):
    """The lane blocks of ``tree``, block ``k`` committed to ``devices[k]``: the blocks themselves
    when ``tree`` was joined from them (:func:`join_lanes`, no copy), else cut on the host (one
    transfer per block, not one device program per leaf)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    blocked = [_blocks_of(x, blocks, devices) for x in leaves]
    if all(b is not None for b in blocked):
        return [jax.tree_util.tree_unflatten(treedef, [b[k] for b in blocked]) for k in range(len(blocks))]
    host = [np.asarray(x) for x in leaves]
    return [jax.tree_util.tree_unflatten(treedef, jax.device_put([h[b] for h in host], d))
            for b, d in zip(blocks, devices)]


def _blocks_of(x, blocks: Sequence[slice], devices: Sequence) -> Optional[list]:
    """``x``'s per-device pieces if it is laid out as ``blocks`` on ``devices``, else ``None``."""
    if not isinstance(x, jax.Array) or x.ndim == 0 or len(x.addressable_shards) != len(devices):
        return None
    pieces = {s.device: s for s in x.addressable_shards}
    out = []
    for b, d in zip(blocks, devices):
        shard = pieces.get(d)
        if shard is None or shard.index[0] != b:
            return None
        out.append(shard.data)
    return out


def join_lanes(parts):
    """The lane blocks ``parts`` as one tree of lanes: laid out over the blocks' devices without
    a copy when the blocks are equal and each on its own device (:func:`split_lanes` takes them
    back as they are), else gathered on the host onto the default device."""
    flat = [jax.tree_util.tree_flatten(p) for p in parts]
    treedef = flat[0][1]
    columns = list(zip(*(leaves for leaves, _ in flat)))
    sharding = _lane_sharding(columns)
    if sharding is not None:
        joined = [jax.make_array_from_single_device_arrays((sum(x.shape[0] for x in xs),) + xs[0].shape[1:],
                                                           sharding, list(xs)) for xs in columns]
    else:
        joined = jax.device_put([np.concatenate([np.asarray(x) for x in xs]) for xs in columns])
    return jax.tree_util.tree_unflatten(treedef, joined)


def _lane_sharding(columns) -> Optional["jax.sharding.NamedSharding"]:
    """The sharding of lanes split evenly over the parts' devices, or ``None`` if the parts are not
    equal blocks of single-device arrays on distinct devices (or there is only one part)."""
    if len(columns) == 0 or len(columns[0]) < 2:
        return None
    if not all(isinstance(x, jax.Array) and len(x.devices()) == 1 for x in columns[0]):
        return None
    devices = [next(iter(x.devices())) for x in columns[0]]
    if len(set(devices)) != len(devices):
        return None
    there = [jax.sharding.SingleDeviceSharding(d) for d in devices]
    if any(not isinstance(x, jax.Array) or x.ndim == 0 or x.shape[0] != xs[0].shape[0] or x.sharding != t
           for xs in columns for x, t in zip(xs, there)):
        return None
    mesh = jax.sharding.Mesh(np.array(devices), (LANES,))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(LANES))


def recorded_in(block: slice, experiments: Sequence[int]) -> tuple:
    """The local indices (within ``block``) of the recorded lanes ``experiments`` that fall in it."""
    return tuple(i - block.start for i in experiments if block.start <= i < block.stop)


_POOLS: dict = {}
"""``{workers: ThreadPoolExecutor}``: kept, a run calls :func:`in_parallel` at every sync point."""
_POOLS_LOCK = threading.Lock()


def in_parallel(fns: Sequence[Callable]) -> list:
    """Call every function of ``fns`` in its own thread; their results in order (the first
    exception is raised). JAX releases the interpreter while a device computes or compiles."""
    if len(fns) == 1:
        return [fns[0]()]
    if threading.current_thread().name.startswith("hrljax-device"):  # nested: its own threads, never a deadlock
        with ThreadPoolExecutor(max_workers=len(fns), thread_name_prefix="hrljax-nested") as pool:
            return [f.result() for f in [pool.submit(f) for f in fns]]
    with _POOLS_LOCK:
        if len(fns) not in _POOLS:
            _POOLS[len(fns)] = ThreadPoolExecutor(max_workers=len(fns), thread_name_prefix="hrljax-device")
        pool = _POOLS[len(fns)]
    return [f.result() for f in [pool.submit(f) for f in fns]]


class Progress:
    """The slowest lane's segment over several devices' schedules, reported when it moves."""

    def __init__(self, count: int, report: Callable[[int], None]):
        self._latest = [0] * count
        self._lock = threading.Lock()
        self._report = report

    def callback(self, k: int) -> Callable[[int], None]:
        def on_progress(min_segment: int) -> None:
            with self._lock:
                self._latest[k] = min_segment
                self._report(min(self._latest))
        return on_progress
