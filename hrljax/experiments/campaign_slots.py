"""Several campaigns side by side, each on its own share of the devices.

A campaign spread over two devices waits, at every sync point, for the device whose block holds
the slowest experiment, and compiles every program once per device. Two campaigns side by side
on one device each keep both devices busy until the last campaign and compile each program once.
:func:`run_side_by_side` hands the campaigns, longest first, to ``slots`` (disjoint groups of
devices): each slot runs one campaign at a time in its own thread and takes the next one when
it is done. A campaign's numbers do not depend on its devices, so the results are those of one
campaign after the other on one device, bit for bit.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, List, Sequence

from hrljax.experiments.thesis_campaigns import Campaign


def device_slots(devices: Sequence, at_once: int) -> List[tuple]:
    """``devices`` cut into ``at_once`` contiguous groups (as even as possible)."""
    from hrljax.engine.devices import lane_blocks

    return [tuple(devices[b]) for b in lane_blocks(len(devices), at_once)]


def longest_first(campaigns: Sequence[Campaign]) -> List[Campaign]:
    """The campaigns with the regular domain's first (their episodes run up to ten times longer),
    then flat GPOMDP (its fit over a long buffer of 150-D scores), then the rest in their order."""
    def weight(c: Campaign) -> int:
        return 2 if c.domain == "regular" else 1 if c.algorithm == "gpomdp" else 0

    return sorted(campaigns, key=weight, reverse=True)  # stable: the given order within a weight


def run_side_by_side(campaigns: Sequence[Campaign], slots: Sequence[tuple],
                     run: Callable[[Campaign, tuple], dict]) -> List[dict]:
    """``run(campaign, devices)`` for every campaign, ``len(slots)`` at a time, each on a free slot's
    devices; returns the statuses in the order of ``campaigns``. The first exception stops the
    hand-out (campaigns already running finish) and is raised."""
    queue = list(longest_first(campaigns))
    lock = threading.Lock()
    results: dict = {}
    failed: list = []

    def worker(devices: tuple) -> None:
        while True:
            with lock:
                if not queue or failed:
                    return
                c = queue.pop(0)
            try:
                results[c.name] = run(c, devices)
            except BaseException as err:  # noqa: BLE001 - re-raised in the caller's thread
                with lock:
                    failed.append(err)
                return

    with ThreadPoolExecutor(max_workers=len(slots), thread_name_prefix="hrljax-campaign") as pool:
        for f in [pool.submit(worker, s) for s in slots]:
            f.result()
    if failed:
        raise failed[0]
    return [results[c.name] for c in campaigns]
