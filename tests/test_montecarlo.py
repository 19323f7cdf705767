"""Chunked Monte Carlo on any executor (analysis.montecarlo): the same bits in this
process, in a process pool and on a Dask cluster; a killed worker's chunks run again; a
chunk's error names the chunk; no worker process outlives its block.

The chunk functions are module-level so that pool and Dask workers import them by name
(this module imports numpy and the module under test only: a worker starts fast)."""

import multiprocessing
import os
import re
import signal
import threading
import uuid
from concurrent.futures import as_completed
from concurrent.futures.process import BrokenProcessPool

import numpy as np
import psutil  # a dependency of dask.distributed
import pytest
from distributed import LocalCluster

from modelfirst.analysis.montecarlo import (
    ChunkError,
    ProcessPool,
    SerialExecutor,
    concatenate_chunks,
    make_executor,
    run_chunks,
)

COUNT, CHUNK, SEED = 45, 7, 20261215  # 7 chunks, the last one of 3 items
CHUNKS = -(-COUNT // CHUNK)


def normal_chunk(seed, first, n, dim):
    """Draws (n, dim) from the chunk's stream, the items' indices and the worker's pid."""
    draws = np.random.default_rng(seed).standard_normal((n, dim))
    return {"item": np.arange(first, first + n), "x": draws, "pid": np.full(n, os.getpid())}


def failing_chunk(seed, first, n, dim, bad, kind=ValueError):
    if first == bad:
        raise kind(f"bad item {first}")
    return normal_chunk(seed, first, n, dim)


def killing_chunk(seed, first, n, dim, marker_dir, victim):
    """Records each run in ``marker_dir``; the run of chunk ``victim`` that finds no
    ``killed`` marker there leaves one and SIGKILLs its own worker process."""
    (marker_dir / f"run-{first}-{uuid.uuid4().hex}").touch()
    if first == victim and not (marker_dir / "killed").exists():
        (marker_dir / "killed").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return normal_chunk(seed, first, n, dim)


def worker_processes() -> set[int]:
    """Pids of this process's children, multiprocessing's own helpers (its resource
    tracker, a fork server: they live as long as this process) left out."""
    multiprocessing.active_children()  # joins the children that have exited
    helpers = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")
    return {
        child.pid
        for child in psutil.Process().children()
        if not any(helper in " ".join(child.cmdline()) for helper in helpers)
    }


def runs_per_chunk(marker_dir) -> list[int]:
    names = [path.name for path in marker_dir.iterdir() if path.name.startswith("run-")]
    return [
        sum(name.split("-")[1] == str(first) for name in names) for first in range(0, COUNT, CHUNK)
    ]


@pytest.fixture(scope="module")
def reference():
    """The serial run (executor None: in this process) and the progress it reported."""
    fractions = []
    out = concatenate_chunks(
        run_chunks(normal_chunk, COUNT, chunk_size=CHUNK, seed=SEED, args=(3,),
                   progress=fractions.append)
    )  # fmt: skip
    return out, fractions


@pytest.fixture(scope="module")
def scheduler():
    """A 2-worker Dask cluster that the tests reach by address (``dask=tcp://...``)."""
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
    ) as cluster:  # fmt: skip
        yield cluster


def test_serial_run_draws_chunk_k_from_the_kth_spawned_seed(reference):
    out, fractions = reference
    np.testing.assert_array_equal(out["item"], np.arange(COUNT))
    spawned = np.random.SeedSequence(SEED).spawn(CHUNKS)
    expected = np.concatenate(
        [np.random.default_rng(spawned[k]).standard_normal((min(CHUNK, COUNT - CHUNK * k), 3))
         for k in range(CHUNKS)]
    )  # fmt: skip
    assert out["x"].tobytes() == expected.tobytes()
    assert np.all(out["pid"] == os.getpid())
    assert fractions == [(k + 1) / CHUNKS for k in range(CHUNKS)]


@pytest.mark.parametrize("spec", ["process=2", "dask", "process=1"])
def test_every_executor_and_worker_count_gives_the_same_bits(spec, reference, scheduler):
    expected, _ = reference
    if spec == "dask":  # the module's 2-worker cluster, by its address
        spec = f"dask={scheduler.scheduler_address}"
    before = worker_processes()
    fractions = []
    with make_executor(spec) as executor:
        squares = [f.result() for f in as_completed([executor.submit(pow, k, 2) for k in range(5)])]
        out = concatenate_chunks(
            run_chunks(normal_chunk, COUNT, chunk_size=CHUNK, seed=SEED, executor=executor,
                       args=(3,), progress=fractions.append)
        )  # fmt: skip
    assert sorted(squares) == [0, 1, 4, 9, 16]
    for key in ("item", "x"):
        assert (
            out[key].dtype == expected[key].dtype and out[key].tobytes() == expected[key].tobytes()
        )
    assert os.getpid() not in out["pid"]  # computed in the workers
    assert fractions == [(k + 1) / CHUNKS for k in range(CHUNKS)]  # in order of completion
    assert worker_processes() == before  # the pool's processes are gone; a remote cluster stays
    assert len(scheduler.scheduler_info["workers"]) == 2


def test_a_killed_pool_worker_breaks_the_pool_and_its_lost_chunks_run_again(reference, tmp_path):
    expected, _ = reference
    victim = 3 * CHUNK
    before = worker_processes()
    with make_executor("process=2") as executor:
        out = concatenate_chunks(
            run_chunks(killing_chunk, COUNT, chunk_size=CHUNK, seed=SEED, executor=executor,
                       args=(3, tmp_path, victim))
        )  # fmt: skip
    assert out["x"].tobytes() == expected["x"].tobytes()
    np.testing.assert_array_equal(out["item"], expected["item"])
    runs = runs_per_chunk(tmp_path)
    assert runs[3] == 2 and min(runs) >= 1  # killed once, then run in the renewed pool
    assert worker_processes() == before


def test_a_pool_that_breaks_more_often_than_allowed_raises_naming_a_lost_chunk(tmp_path):
    with make_executor("process=2") as executor, pytest.raises(ChunkError) as error:
        run_chunks(killing_chunk, COUNT, chunk_size=CHUNK, seed=SEED, executor=executor,
                   args=(3, tmp_path, 2 * CHUNK), restarts=0)  # fmt: skip
    assert isinstance(error.value.__cause__, BrokenProcessPool)
    assert str(error.value).startswith(f"chunk {error.value.index} (items {error.value.first}..")
    assert "BrokenProcessPool" in str(error.value)


def test_a_killed_dask_worker_is_replaced_and_the_scheduler_runs_its_chunks_again(
    reference, tmp_path
):
    expected, _ = reference
    victim = 4 * CHUNK
    before = worker_processes()
    threads = threading.active_count()
    with make_executor("dask=2") as executor:
        out = concatenate_chunks(
            run_chunks(killing_chunk, COUNT, chunk_size=CHUNK, seed=SEED, executor=executor,
                       args=(3, tmp_path, victim))
        )  # fmt: skip
    assert out["x"].tobytes() == expected["x"].tobytes()
    np.testing.assert_array_equal(out["item"], expected["item"])
    runs = runs_per_chunk(tmp_path)
    # The victim ran twice; a chunk whose result only the dead worker held may rerun too.
    assert runs[4] == 2 and min(runs) >= 1
    assert worker_processes() == before  # the LocalCluster's workers (and the restarted one)
    assert threading.active_count() <= threads + 1  # + distributed's offload thread, at most


@pytest.mark.parametrize("spec", ["serial", "process=2", "dask"])
def test_an_exception_in_a_chunk_is_raised_again_naming_the_chunk(spec, scheduler):
    if spec == "dask":
        spec = f"dask={scheduler.scheduler_address}"
    before = worker_processes()
    with make_executor(spec) as executor, pytest.raises(ChunkError) as error:
        run_chunks(failing_chunk, COUNT, chunk_size=CHUNK, seed=SEED, executor=executor,
                   args=(3, 3 * CHUNK))  # fmt: skip
    assert str(error.value) == "chunk 3 (items 21..27) failed: ValueError: bad item 21"
    assert (error.value.index, error.value.first, error.value.count) == (3, 21, 7)
    assert isinstance(error.value.__cause__, ValueError)
    assert worker_processes() == before


@pytest.mark.parametrize("spec", ["serial", "process=2"])
def test_a_system_exit_in_a_chunk_is_a_chunk_error_in_process_and_in_a_pool(spec):
    with make_executor(spec) as executor, pytest.raises(ChunkError) as error:
        run_chunks(failing_chunk, COUNT, chunk_size=CHUNK, seed=SEED, executor=executor,
                   args=(3, 0, SystemExit))  # fmt: skip
    assert str(error.value) == "chunk 0 (items 0..6) failed: SystemExit: bad item 0"
    assert isinstance(error.value.__cause__, SystemExit)


@pytest.mark.parametrize(
    ("spec", "kwargs", "kind", "message"),
    [
        ("dask=notaurl", {}, ValueError, "scheduler address SCHEME://HOST:PORT"),
        ("dask=tcp://host", {}, ValueError, "found 'dask=tcp://host'"),
        ("dask=http://host:8786", {}, ValueError, "scheme one of tcp, tls, ws, wss"),
        ("process=0", {}, ValueError, "needs N >= 1 worker; found 'process=0'"),
        ("process=two", {}, ValueError, "needs an integer N >= 1; found 'process=two'"),
        ("threads", {}, ValueError, "unknown executor 'threads'; valid: serial, process"),
        ("serial=2", {}, ValueError, "'serial' takes no value"),
        (2, {}, TypeError, "spec must be a str; found int"),
        ("process=2", {"workers": 2}, ValueError, "found workers=2 with 'process=2'"),
        ("process", {"workers": 0}, ValueError, "workers must be an integer >= 1; found 0"),
        ("process", {"start_method": "vfork"}, ValueError, "unknown start_method 'vfork'"),
    ],
)
def test_bad_executor_specs_are_refused(spec, kwargs, kind, message):
    with pytest.raises(kind, match=re.escape(message)):
        with make_executor(spec, **kwargs):
            pass


def test_bad_run_arguments_are_refused():
    from pydrake.systems.framework import DiagramBuilder

    ok = {"chunk_size": CHUNK, "seed": SEED, "args": (3,)}
    with pytest.raises(ValueError, match="count must be an integer >= 1; found 0"):
        run_chunks(normal_chunk, 0, **ok)
    with pytest.raises(ValueError, match="seed must be an integer >= 0; found -1"):
        run_chunks(normal_chunk, COUNT, **(ok | {"seed": -1}))
    with pytest.raises(TypeError, match=r"chunk_size must be an integer >= 1; found float 2\.5"):
        run_chunks(normal_chunk, COUNT, **(ok | {"chunk_size": 2.5}))
    with pytest.raises(TypeError, match=r"client.get_executor\(\)\); found object"):
        run_chunks(normal_chunk, COUNT, executor=object(), **ok)
    with pytest.raises(TypeError, match=r"must pickle .* never a Drake object"):
        run_chunks(normal_chunk, COUNT, **(ok | {"args": (DiagramBuilder(),)}))
    with pytest.raises(TypeError, match="must pickle"):
        run_chunks(lambda seed, first, n: first, COUNT, chunk_size=CHUNK, seed=SEED)
    with pytest.raises(TypeError, match="args must be a tuple; found list"):
        run_chunks(normal_chunk, COUNT, **(ok | {"args": [3]}))


def test_concatenation_joins_arrays_and_dicts_and_refuses_mismatched_keys():
    parts = [np.arange(3), np.arange(3, 5)]
    np.testing.assert_array_equal(concatenate_chunks(parts), np.arange(5))
    joined = concatenate_chunks([{"a": p, "b": 2 * p} for p in parts])
    np.testing.assert_array_equal(joined["b"], 2 * np.arange(5))
    with pytest.raises(ValueError, match=r"chunk 1 result has keys \['b'\]; expected \['a'\]"):
        concatenate_chunks([{"a": parts[0]}, {"b": parts[1]}])
    with pytest.raises(ValueError, match="at least one chunk result; found none"):
        concatenate_chunks([])
    with pytest.raises(TypeError, match="list of chunk results; found dict"):
        concatenate_chunks({"a": parts[0]})


def test_serial_executor_runs_at_submit_and_refuses_work_after_shutdown():
    with SerialExecutor() as executor:
        future = executor.submit(divmod, 7, 2)
        assert future.done() and future.result() == (3, 1)
        assert isinstance(executor.submit(divmod, 1, 0).exception(), ZeroDivisionError)
    with pytest.raises(RuntimeError, match="after shutdown"):
        executor.submit(divmod, 7, 2)


def test_process_pool_renewal_replaces_the_processes():
    with ProcessPool(1) as pool:
        first = pool.submit(os.getpid).result()
        pool.renew()
        assert pool.submit(os.getpid).result() != first


def test_safety_montecarlo_on_dask_matches_in_process(monkeypatch, scheduler):
    from modelfirst.diagrams.scenarios import safety

    monkeypatch.setattr(safety, "MC_CHUNK", 8)
    serial = safety.run_montecarlo(40, 3, 60, 5, 0)
    remote = safety.run_montecarlo(40, 3, 60, 5, 2, executor=f"dask={scheduler.scheduler_address}")
    assert list(remote) == list(serial)
    for key, value in serial.items():
        assert remote[key].tobytes() == value.tobytes(), key
