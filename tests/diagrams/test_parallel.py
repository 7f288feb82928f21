"""Independent runs: serial, on a process pool, and on a Dask cluster on loopback."""

import pytest

from diagrams.parallel import map_tasks


def _square_plus(x, y):
    return x * x + y


def test_serial_and_process_pool_agree_in_order():
    tasks = [(k, 1) for k in range(6)]
    want = [k * k + 1 for k in range(6)]
    assert map_tasks(_square_plus, tasks, workers=1) == want
    assert map_tasks(_square_plus, tasks, workers=2) == want
    with pytest.raises(ValueError, match="workers: expected a positive"):
        map_tasks(_square_plus, tasks, workers=0)


def test_dask_local_cluster_on_loopback():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        got = map_tasks(_square_plus, [(2, 0), (3, 1)], scheduler=cluster.scheduler_address)
    assert got == [4, 10]


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot reach the Dask scheduler"):
        map_tasks(_square_plus, [(1, 1)], scheduler="tcp://127.0.0.1:9", connect_timeout_s=1.0)


def test_on_result_sees_every_run_once_with_its_index():
    tasks = [(k, 0) for k in range(4)]
    for workers in (1, 2):
        seen: dict[int, int] = {}
        got = map_tasks(_square_plus, tasks, workers=workers, on_result=seen.setdefault)
        assert got == [0, 1, 4, 9]
        assert seen == {0: 0, 1: 1, 2: 4, 3: 9}
