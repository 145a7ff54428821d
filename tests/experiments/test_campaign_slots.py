"""Campaigns side by side: a fixed slot for each (so a warm compilation cache, whose programs are
bound to their device, is hit), every campaign run once, and a slot that is done takes over."""
import threading
import time

from hrljax.experiments.campaign_slots import estimated_cost, run_side_by_side, slot_plan
from hrljax.experiments.thesis_campaigns import campaigns


def test_the_chapter_s_plan_balances_the_estimated_work():
    plan = slot_plan(campaigns("thesis"), 2)
    names = [[c.name for c in q] for q in plan]
    assert names[0][0] == "h-pgpe-regular" and names[1][0] == "h-pi-regular"
    assert sorted(sum(names, [])) == sorted(c.name for c in campaigns("thesis"))
    work = [sum(estimated_cost(c) for c in q) for q in plan]
    assert abs(work[0] - work[1]) <= 1, work
    assert slot_plan(campaigns("thesis"), 2) == plan  # the same every time: no clock involved
    assert [len(q) for q in slot_plan(campaigns("thesis"), 1)] == [11]


def test_each_slot_runs_its_own_list_when_the_estimates_hold():
    ran, lock = {}, threading.Lock()

    def run(c, devices):
        time.sleep(0.02 * estimated_cost(c))
        with lock:
            ran[c.name] = devices
        return c.name

    chosen = campaigns("thesis")
    assert run_side_by_side(chosen, [("d0",), ("d1",)], run) == [c.name for c in chosen]
    plan = slot_plan(chosen, 2)
    for k, q in enumerate(plan):
        for c in q[:-1]:  # the last of a list may be taken over by a slot that finished first
            assert ran[c.name] == (f"d{k}",), c.name


def test_a_slot_that_is_done_takes_the_other_s_last_campaign():
    ran, lock = {}, threading.Lock()
    chosen = campaigns("thesis")
    plan = slot_plan(chosen, 2)
    slow = plan[1][0].name  # slot 1's first campaign stalls: slot 0 must take over slot 1's list

    def run(c, devices):
        time.sleep(0.5 if c.name == slow else 0.001)
        with lock:
            ran[c.name] = devices
        return c.name

    run_side_by_side(chosen, [("d0",), ("d1",)], run)
    assert len(ran) == len(chosen)
    assert ran[slow] == ("d1",) and ran[plan[1][-1].name] == ("d0",)
