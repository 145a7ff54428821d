"""hrljax.cluster without JAX's distributed runtime: addresses, experiment ranges, the rendezvous
(threads on 127.0.0.1 playing the processes) and a share's local view of a run."""
import socket
import threading

import pytest

from hrljax import cluster
from hrljax.cluster import Address, ClusterError, experiment_range, parse_address, rendezvous
from hrljax.cluster_run import Share
from hrljax.engine.advance import Recording


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_parse_address():
    assert parse_address("node001:12345") == Address("node001", 12345)
    assert parse_address(" 10.0.0.1:80 ") == Address("10.0.0.1", 80)
    assert parse_address("[::1]:5000") == Address("::1", 5000) and str(Address("::1", 5000)) == "[::1]:5000"
    for bad, words in [("node001", "is not HOST:PORT"), (":123", "is not HOST:PORT"), ("::1:5000", "is not HOST:PORT"),
                       ("h:0", "1..65535"), ("h:70000", "1..65535"), ("h:port", "1..65535")]:
        with pytest.raises(ValueError, match=words):
            parse_address(bad)


@pytest.mark.parametrize("n,p", [(100, 1), (100, 3), (7, 7), (10, 4), (5, 2)])
def test_experiment_ranges_cover_the_run_in_order_as_evenly_as_possible(n, p):
    ranges = [experiment_range(n, k, p) for k in range(p)]
    assert [f for f, _ in ranges] == [sum(c for _, c in ranges[:k]) for k in range(p)]  # contiguous, in order
    assert sum(c for _, c in ranges) == n
    counts = [c for _, c in ranges]
    assert max(counts) - min(counts) <= 1 and counts == sorted(counts, reverse=True)
    assert experiment_range(10, 1, 4) == (3, 3) and experiment_range(10, 3, 4) == (8, 2)


def test_experiment_range_refuses_more_processes_than_experiments():
    with pytest.raises(ValueError, match="3 experiments cannot be shared by 4 processes"):
        experiment_range(3, 0, 4)
    with pytest.raises(ValueError, match="need 0 <= process < processes"):
        experiment_range(10, 2, 2)


def meet(port, ids, num_processes, timeout=10.0, settings=lambda k: {"epochs": 3}):
    """Run ``rendezvous`` for each process id of ``ids`` in its own thread; ``{id: None or the error}``."""
    outcome = {}

    def one(k):
        try:
            rendezvous(Address("127.0.0.1", port), k, num_processes, timeout, settings(k))
            outcome[k] = None
        except ClusterError as err:
            outcome[k] = str(err)

    threads = [threading.Thread(target=one, args=(k,)) for k in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return outcome


def test_rendezvous_of_three_processes_then_the_port_is_free_again():
    port = free_port()
    assert meet(port, [2, 0, 1], 3) == {0: None, 1: None, 2: None}
    with socket.create_server(("", port)):  # what JAX's coordinator does next: bind the same port
        pass


def test_a_process_started_with_other_settings_stops_every_process_in_words():
    out = meet(free_port(), [0, 1, 2], 3, timeout=3.0, settings=lambda k: {"epochs": 4 if k == 2 else 3})
    words = "process 2 runs other settings than process 0 (epochs: process 0 3, process 2 4)"
    assert words in out[0] and words in out[2]
    # process 1 hears it too if it had connected before process 0 gave up, else it finds no coordinator
    assert words in out[1] or "did not answer within 3 s" in out[1]


def test_two_processes_with_one_id_stop_the_rendezvous():
    out = meet(free_port(), [0, 1, 1], 3, timeout=5.0)
    assert "two processes were started with --process-id 1" in out[0]


def test_no_coordinator_is_an_error_within_the_timeout_not_an_abort():
    port = free_port()
    out = meet(port, [1], 2, timeout=0.5)
    assert out[1].startswith(f"process 1: the coordinator 127.0.0.1:{port} did not answer within 0.5 s")


def test_process_0_alone_names_the_missing_processes():
    port = free_port()
    out = meet(port, [0], 3, timeout=0.5)
    assert out[0] == f"processes 1, 2 of 3 did not reach the coordinator 127.0.0.1:{port} within 0.5 s"


def test_a_port_in_use_on_process_0s_machine():
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        out = meet(port, [0], 2, timeout=0.5)
    assert f"process 0 cannot listen on port {port}" in out[0] and "choose a free port" in out[0]


def test_a_single_process_exchanges_nothing():
    import numpy as np

    tree = {"J": np.arange(3.0), "n": np.arange(3)}
    assert cluster.process_count() == 1
    rows = cluster.gather_rows(tree)
    assert rows["J"].tolist() == [0.0, 1.0, 2.0] and rows["n"].dtype == tree["n"].dtype
    assert cluster.broadcast_json({"a": 1}) == {"a": 1}


def test_a_share_is_its_process_s_contiguous_lanes_and_the_whole_run_s_settings():
    record = Recording(trajectory_experiments=(7, 2), fit_params={"high": None})
    shares = [Share(10, 5, None, record, process_id=k, num_processes=3) for k in range(3)]
    assert [(s.first, s.count) for s in shares] == [(0, 4), (4, 3), (7, 3)]
    assert [s.local(10, 5, None, record)[:3] for s in shares] == [(4, 5, None), (3, 9, None), (3, 12, None)]
    assert [s.local_record().trajectory_experiments for s in shares] == [(2,), (), (0,)]
    assert [s._recorded(k) for k, s in enumerate(shares)] == [[1], [], [0]]
    local = {"experiments": 3, "first_experiment": 12, "epochs": 25, "record": {"trajectory_experiments": [0]}}
    whole = shares[2].settings(local)
    assert whole["experiments"] == 10 and whole["first_experiment"] == 5 and whole["epochs"] == 25
    assert whole["record"]["trajectory_experiments"] == [7, 2] and whole["record"]["fit_params"] == ["high"]
    grid = Share(6, 0, [0, 1, 2, 0, 1, 2], process_id=1, num_processes=2)
    assert grid.local(6, 0, [0, 1, 2, 0, 1, 2], None)[:3] == (3, 0, (0, 1, 2))
    assert grid.settings({"experiments": 3, "experiment_ids": [0, 1, 2]})["experiment_ids"] == [0, 1, 2, 0, 1, 2]
    with pytest.raises(ValueError, match="the share was made for 10 lanes from 5"):
        shares[0].local(10, 0, None, record)
