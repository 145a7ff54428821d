"""Several campaigns side by side, each on its own share of the devices.

A campaign spread over two devices waits, at every sync point, for the device whose block holds
the slowest experiment, and compiles every program once per device. Two campaigns side by side
on one device each keep both devices busy until the last campaign and compile each program once.
:func:`run_side_by_side` runs the campaigns on ``slots`` (disjoint groups of devices), each slot
one campaign at a time in its own thread.

Which slot runs which campaign is fixed in advance (:func:`slot_plan`: longest first, each to the
slot with the least estimated work so far), because a compiled program is bound to its device:
JAX's persistent compilation cache keys it by the device, so a campaign that ran on the other
device last time compiles again (measured: 46-62 s for each small-domain hierarchical campaign
of a chapter run whose cache was warm). A slot that has finished its own campaigns takes the
last one still waiting in another slot's list, so an estimate that is off costs a compilation,
never an idle device. A campaign's numbers do not depend on its devices, so the results are
those of one campaign after the other on one device, bit for bit.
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


def estimated_cost(c: Campaign) -> int:
    """A campaign's run time in rough units of 50 s of one core (the chapter's float64 run on this
    project's 2-core machine: regular domain 510-535 s, H-GPOMDP 187 s, flat GPOMDP 143 s, the
    other small hierarchical ones 88-141 s, flat PGPE / REPS / RWR 38-56 s)."""
    if c.domain == "regular":
        return 10  # episodes up to ten times longer
    if c.algorithm == "h-gpomdp":
        return 4  # frequent low-level fits
    if c.algorithm in ("gpomdp", "h-pgpe", "h-pi"):
        return 3  # flat GPOMDP for its fit over a long buffer of 150-D scores, the others for their two levels
    return 1


def longest_first(campaigns: Sequence[Campaign]) -> List[Campaign]:
    """The campaigns by :func:`estimated_cost`, largest first (stable: the given order within a cost)."""
    return sorted(campaigns, key=estimated_cost, reverse=True)


def slot_plan(campaigns: Sequence[Campaign], n_slots: int) -> List[List[Campaign]]:
    """Each slot's campaigns, in the order it runs them: :func:`longest_first`, each campaign to the
    slot with the least estimated work so far (the first such slot)."""
    plan: List[List[Campaign]] = [[] for _ in range(n_slots)]
    work = [0] * n_slots
    for c in longest_first(campaigns):
        k = work.index(min(work))
        plan[k].append(c)
        work[k] += estimated_cost(c)
    return plan


def run_side_by_side(campaigns: Sequence[Campaign], slots: Sequence[tuple],
                     run: Callable[[Campaign, tuple], dict]) -> List[dict]:
    """``run(campaign, devices)`` for every campaign, ``len(slots)`` at a time, each slot through its
    list of :func:`slot_plan`, then through the other lists' last campaigns; returns the statuses in
    the order of ``campaigns``. The first exception stops the hand-out (campaigns already running
    finish) and is raised."""
    queues = slot_plan(campaigns, len(slots))
    lock = threading.Lock()
    results: dict = {}
    failed: list = []

    def take(k: int):
        if queues[k]:
            return queues[k].pop(0)
        others = [q for q in queues if q]
        return max(others, key=len).pop() if others else None  # the last of the longest list left

    def worker(k: int) -> None:
        devices = slots[k]
        while True:
            with lock:
                c = None if failed else take(k)
                if c is None:
                    return
            try:
                results[c.name] = run(c, devices)
            except BaseException as err:  # noqa: BLE001 - re-raised in the caller's thread
                with lock:
                    failed.append(err)
                return

    with ThreadPoolExecutor(max_workers=len(slots), thread_name_prefix="hrljax-campaign") as pool:
        for f in [pool.submit(worker, k) for k in range(len(slots))]:
            f.result()
    if failed:
        raise failed[0]
    return [results[c.name] for c in campaigns]
