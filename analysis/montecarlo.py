r"""Monte Carlo in chunks on any ``concurrent.futures.Executor``: in this process, a local
process pool, or a Dask distributed cluster, with the same results bit for bit.

A sweep of ``count`` items (worlds, initial states, parameter draws) is cut into chunks
of ``chunk_size`` items; chunk :math:`k` holds items
:math:`[k\,c,\ \min((k + 1)\,c,\ N))` and gets its own random stream,

.. math::

    \mathrm{seed}_k = \mathtt{SeedSequence}(\mathrm{seed},\ \mathrm{spawn\_key} = (k,))
    \equiv \mathtt{SeedSequence}(\mathrm{seed}).\mathtt{spawn}(K)[k],

so what a chunk computes depends on (``seed``, ``chunk_size``, its index) only — not on
which worker ran it, in which order, how many workers there were, or whether it ran
twice because a worker died. Results come back in chunk order. They depend on
``chunk_size`` (the draws of chunk :math:`k` come from stream :math:`k`): keep it fixed
across runs to compare them, or draw per item from
``numpy.random.default_rng([seed.entropy, item])`` inside the chunk function, which makes
them independent of the chunking too (the ``safety-montecarlo`` scenario does that).

The chunk function is a module-level function of an importable module,
``fn(seed, first, n, *args)`` with ``seed`` the chunk's ``numpy.random.SeedSequence``,
items ``first .. first + n - 1``, returning an array (items along axis 0) or a dict of
such arrays; ``args`` is a picklable description of the work (model dataclasses, gains,
options, arrays), never a Drake object (Diagrams, Contexts and Simulators do not pickle:
build them inside the chunk function). :func:`run_chunks` checks that ``fn`` and ``args``
pickle before anything runs, whatever the executor, so a serial run fails as a cluster
would.

Executors (:func:`make_executor` specs):

* ``"serial"`` — :class:`SerialExecutor`, in this process;
* ``"process"``, ``"process=N"`` — :class:`ProcessPool`, N local processes
  (:data:`START_METHOD`); a pool whose worker process died (``BrokenProcessPool``) is
  replaced and the lost chunks are run again;
* ``"dask"``, ``"dask=N"`` — a ``distributed.LocalCluster`` of N single-threaded worker
  processes, closed at the end;
* ``"dask=tcp://HOST:PORT"`` — a running Dask scheduler (``dask scheduler`` on one machine,
  ``dask worker tcp://HOST:PORT`` on each machine that computes); the scheduler runs a dead
  worker's tasks again on the others (``distributed.scheduler.allowed-failures``, 3 by
  default).

Example
-------
The ``safety-montecarlo`` scenario's task, 1000 worlds of 8 circles for 400 steps, on two
local processes:

>>> from modelfirst.analysis.montecarlo import concatenate_chunks, make_executor, run_chunks
>>> from modelfirst.diagrams.scenarios.safety import montecarlo_chunk
>>> with make_executor("process=2") as executor:
...     out = concatenate_chunks(run_chunks(montecarlo_chunk, 1000, chunk_size=100, seed=0,
...                                         executor=executor, args=(8, 400)))
>>> int((out["min_clearance_with_filter"] < 0).sum()), out["start"].shape
(0, (1000, 3))

References
----------
NumPy, "Parallel random number generation" (``SeedSequence.spawn``); Dask distributed,
"Futures" and "Worker resilience".
"""

from __future__ import annotations

import contextlib
import logging
import numbers
import os
import pickle
import queue
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError, Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_all_start_methods, get_context
from urllib.parse import urlsplit

import numpy as np

START_METHOD = "fork" if "fork" in get_all_start_methods() else "spawn"
"""Default start method of :class:`ProcessPool`: ``fork`` where it exists, else
``spawn``. A forked worker inherits the parent's imported modules (pydrake, numba's
compiled kernels): it starts in milliseconds, where ``spawn`` or a fresh ``forkserver``
re-imports the task's module (2 s for a scenario module here, nearly what the whole
1000-world ``safety-montecarlo`` sweep takes on one core, 2.6 s). Forking is safe for tasks that
compute (numpy, numba ``njit`` kernels without ``parallel=True``, a Drake diagram built
inside the task): the parent's other threads (Meshcat's server, a Dask client's event
loop, OpenBLAS's pool, which has its own fork handlers) do not exist in the child, and the
task must not use what they own. Pass ``start_method="forkserver"`` or ``"spawn"`` to
:func:`make_executor` for a task that needs a fresh interpreter (one that starts threads
at import, or uses a numba threading layer)."""

EXECUTOR_SPECS = ("serial", "process[=N]", "dask[=N]", "dask=tcp://HOST:PORT")
"""The forms of a :func:`make_executor` spec."""

DASK_SCHEMES = ("tcp", "tls", "ws", "wss")
"""Address schemes of a Dask scheduler that ``dask=SCHEME://HOST:PORT`` accepts."""


class ChunkError(RuntimeError):
    """A chunk raised, or was lost and could not be run again. ``index``: the chunk;
    ``first``, ``count``: its items; ``__cause__``: the original exception."""

    def __init__(self, index: int, first: int, count: int, cause: BaseException):
        self.index, self.first, self.count = index, first, count
        super().__init__(
            f"chunk {index} (items {first}..{first + count - 1}) failed: "
            f"{type(cause).__name__}: {cause}"
        )


class SerialExecutor(Executor):
    """An ``Executor`` that runs each task in this process when it is submitted; its
    futures are done on return (``as_completed`` and ``wait`` work as with a pool). A
    task's ``SystemExit`` (Drake's Riccati solver raises one on a semidefinite Q) goes
    into its future, as a pool worker sends it back; ``KeyboardInterrupt`` propagates."""

    def __init__(self):
        self._shut = False

    def submit(self, fn, /, *args, **kwargs) -> Future:
        """Run ``fn(*args, **kwargs)`` now; the future holds its result or exception."""
        if self._shut:
            raise RuntimeError("cannot schedule new futures after shutdown")
        future = Future()
        future.set_running_or_notify_cancel()
        try:
            result = fn(*args, **kwargs)
        except (Exception, SystemExit) as error:
            future.set_exception(error)
        else:
            future.set_result(result)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Refuse further tasks (nothing is ever pending)."""
        self._shut = True


class ProcessPool(Executor):
    """A ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes started with
    ``start_method`` (default :data:`START_METHOD`) that can be renewed after one of its
    processes died: a killed process breaks the whole pool (every pending future raises
    ``BrokenProcessPool``); :meth:`renew` replaces it, and :func:`run_chunks` does so and
    runs the lost chunks again."""

    def __init__(self, workers: int, *, start_method: str = START_METHOD):
        self.workers = _check_int("workers", workers)
        methods = get_all_start_methods()
        if start_method not in methods:
            raise ValueError(f"unknown start_method {start_method!r}; valid: {', '.join(methods)}")
        self.start_method = start_method
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=get_context(self.start_method))

    def submit(self, fn, /, *args, **kwargs) -> Future:
        """Submit ``fn(*args, **kwargs)`` to the current pool."""
        return self._pool.submit(fn, *args, **kwargs)

    def renew(self) -> None:
        """Shut the current pool down (waiting for its processes) and start a new one."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._new_pool()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Shut the current pool down (``ProcessPoolExecutor.shutdown``)."""
        self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)


def _check_int(name: str, value, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``, or a TypeError / ValueError saying what was
    found."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(
            f"{name} must be an integer >= {minimum}; found {type(value).__name__} {value!r}"
        )
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; found {value}")
    return int(value)


def _parse_spec(spec: str) -> tuple[str, int | str | None]:
    """(kind, value) of a spec: ("serial", None), ("process", N | None),
    ("dask", N | None | address)."""
    if not isinstance(spec, str):
        raise TypeError(f"executor spec must be a str; found {type(spec).__name__} {spec!r}")
    kind, has_value, value = spec.strip().partition("=")
    valid = ", ".join(EXECUTOR_SPECS)
    if kind not in ("serial", "process", "dask"):
        raise ValueError(f"unknown executor {spec!r}; valid: {valid}")
    if not has_value:
        return kind, None
    if kind == "serial":
        raise ValueError(f"executor 'serial' takes no value; found {spec!r}")
    if value.isdigit():
        if int(value) < 1:
            raise ValueError(f"executor {kind}=N needs N >= 1 worker; found {spec!r}")
        return kind, int(value)
    if kind == "process":
        raise ValueError(f"executor process=N needs an integer N >= 1; found {spec!r}")
    address = urlsplit(value)
    try:
        port = address.port
    except ValueError:
        port = None
    if address.scheme not in DASK_SCHEMES or not address.hostname or port is None:
        raise ValueError(
            f"executor dask=ADDRESS needs a scheduler address SCHEME://HOST:PORT (scheme one "
            f"of {', '.join(DASK_SCHEMES)}) or a worker count; found {spec!r}"
        )
    return kind, value


@contextlib.contextmanager
def make_executor(
    spec: str = "process", *, workers: int | None = None, start_method: str = START_METHOD
) -> Iterator[Executor]:
    """A context manager yielding the ``concurrent.futures.Executor`` that ``spec`` names,
    shut down (pool joined, Dask client and local cluster closed) when the block exits,
    even on an exception.

    Parameters
    ----------
    spec : str
        ``"serial"`` (this process), ``"process"`` / ``"process=N"`` (a
        :class:`ProcessPool` of N processes), ``"dask"`` / ``"dask=N"`` (a
        ``distributed.LocalCluster`` of N worker processes with one thread each, on
        127.0.0.1), ``"dask=tcp://HOST:PORT"`` (a client of a running scheduler; the
        cluster is left running). Any other form is a ``ValueError``. Within a Dask block
        the ``distributed`` logger passes warnings and errors only (its INFO lines reach
        the root logger's handler when an application has set one).
    workers : int, optional
        Worker count for ``"process"`` and ``"dask"`` without ``=N`` (default
        ``os.cpu_count()``); an error with a spec that fixes it or names a scheduler.
    start_method : str
        Start method of a process pool (:data:`START_METHOD`); Dask's worker processes
        use Dask's own (``distributed.worker.multiprocessing-method``, spawn).

    Yields
    ------
    concurrent.futures.Executor
        :class:`SerialExecutor`, :class:`ProcessPool` or
        ``distributed.cfexecutor.ClientExecutor`` (``Client.get_executor(pure=False)``): their
        futures are ``concurrent.futures.Future`` (``as_completed`` works on them).

    Example
    -------
    >>> with make_executor("dask=2") as executor:  # doctest: +SKIP
    ...     results = run_chunks(chunk, 1000, chunk_size=100, seed=0, executor=executor)
    """
    kind, value = _parse_spec(spec)
    if workers is not None:
        _check_int("workers", workers)
        if kind == "serial" or value is not None:
            raise ValueError(
                f"workers applies to the specs 'process' and 'dask' without a value; "
                f"found workers={workers} with {spec!r}"
            )
    count = value if isinstance(value, int) else (workers or os.cpu_count() or 1)
    if kind == "serial":
        with SerialExecutor() as executor:
            yield executor
    elif kind == "process":
        with ProcessPool(count, start_method=start_method) as executor:
            yield executor
    else:
        from distributed import Client, LocalCluster

        with contextlib.ExitStack() as stack:
            logger = logging.getLogger("distributed")
            stack.callback(logger.setLevel, logger.level)
            logger.setLevel(logging.WARNING)
            if isinstance(value, str):
                client = stack.enter_context(Client(value, set_as_default=False))
            else:
                cluster = stack.enter_context(
                    LocalCluster(
                        n_workers=count,
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        dashboard_address="127.0.0.1:0",  # its HTTP routes on a free port
                    )
                )
                client = stack.enter_context(Client(cluster, set_as_default=False))
            # pure=False: every submit is a task of its own, as in a pool (with Dask's
            # default, a task equal to one still in memory would return its result).
            yield stack.enter_context(client.get_executor(pure=False))


def _chunks(count: int, chunk_size: int) -> list[tuple[int, int, int]]:
    """(index, first item, item count) of each chunk."""
    return [
        (k, first, min(chunk_size, count - first))
        for k, first in enumerate(range(0, count, chunk_size))
    ]


def run_chunks(
    fn: Callable,
    count: int,
    *,
    chunk_size: int,
    seed: int,
    executor: Executor | None = None,
    progress: Callable[[float], None] | None = None,
    args: tuple = (),
    restarts: int = 2,
) -> list:
    r"""Run ``fn(seed_k, first, n, *args)`` over ``count`` items in chunks of ``chunk_size``
    on ``executor``; the chunks' results in chunk order.

    Parameters
    ----------
    fn : callable
        Module-level function ``fn(seed, first, n, *args)``: ``seed`` the chunk's
        ``numpy.random.SeedSequence(seed, spawn_key=(k,))``, items ``first .. first + n -
        1``; returns an array or a dict of arrays (items along axis 0). It must be a pure
        function of its arguments: a chunk may run twice.
    count, chunk_size : int
        Items (>= 1) and items per chunk (>= 1; the last chunk holds the rest).
    seed : int
        Root seed (>= 0) of the run.
    executor : concurrent.futures.Executor, optional
        Where the chunks run (:func:`make_executor`); None: in this process
        (:class:`SerialExecutor`). For a Dask ``Client`` of your own, pass
        ``client.get_executor(pure=False)``.
    progress : callable, optional
        ``progress(fraction)``, called in this thread after each chunk with the fraction
        of chunks done (a CLI passes ``lambda f: session.progress(f, label)``).
    args : tuple
        Further arguments of ``fn``: picklable (checked before anything runs).
    restarts : int
        How many times a :class:`ProcessPool` whose worker process died is renewed to run
        its lost chunks again (>= 0).

    Returns
    -------
    list
        ``fn``'s results, chunk 0 first; bitwise identical for every executor and number
        of workers (:func:`concatenate_chunks` joins them).

    Raises
    ------
    ChunkError
        When a chunk raised (the first one seen; the chunks not started are cancelled), or
        was lost with its worker more than ``restarts`` times (with an executor other than
        :class:`ProcessPool`, at the first loss; Dask re-runs lost tasks itself and raises
        ``KilledWorker`` after its allowed failures). A broken pool loses every chunk in
        flight: the one named is the first of them, not necessarily the one whose process
        died.
    """
    if not callable(fn):
        raise TypeError(f"fn must be callable; found {type(fn).__name__}")
    count, chunk_size = _check_int("count", count), _check_int("chunk_size", chunk_size)
    seed = _check_int("seed", seed, 0)
    if executor is None:
        executor = SerialExecutor()
    if not isinstance(executor, Executor):
        raise TypeError(
            "executor must be a concurrent.futures.Executor (make_executor(spec); for a Dask "
            f"Client, client.get_executor()); found {type(executor).__name__}"
        )
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be callable or None; found {type(progress).__name__}")
    if not isinstance(args, tuple):
        raise TypeError(f"args must be a tuple; found {type(args).__name__}")
    restarts = _check_int("restarts", restarts, 0)
    try:
        pickle.dumps((fn, args))
    except Exception as error:
        raise TypeError(
            "fn and args are shipped to worker processes and must pickle (a module-level "
            "function; a description of the model: dataclasses, gains, arrays, never a "
            f"Drake object); pickling failed: {type(error).__name__}: {error}"
        ) from error
    chunks = _chunks(count, chunk_size)
    results: dict[int, object] = {}
    todo, renewals = chunks, 0
    while todo:
        lost = _run_pending(executor, fn, seed, args, todo, results, len(chunks), progress)
        if lost and (not isinstance(executor, ProcessPool) or renewals == restarts):
            (k, first, n), error = lost[0]
            raise ChunkError(k, first, n, error) from error
        if lost:
            executor.renew()
            renewals += 1
        todo = [chunk for chunk, _ in lost]
    return [results[k] for k in range(len(chunks))]


def _run_pending(executor, fn, seed, args, todo, results, total, progress) -> list:
    """Submit the chunks ``todo``, store their results in ``results`` as they finish
    (``progress`` after each); return the chunks lost with a broken process pool, with
    their error. Any other error cancels what has not started and raises ChunkError."""
    done: queue.SimpleQueue = queue.SimpleQueue()
    futures: dict[Future, tuple[int, int, int]] = {}
    lost = []

    def collect(future):
        chunk = futures[future]
        if future.cancelled():
            error = CancelledError("cancelled by the executor")
        else:
            error = future.exception()
        if error is None:
            results[chunk[0]] = future.result()
            if progress is not None:
                progress(len(results) / total)
        elif isinstance(error, BrokenProcessPool):
            lost.append((chunk, error))
        else:
            for other in futures:
                other.cancel()
            raise ChunkError(*chunk, error) from error

    waiting = 0
    for chunk in todo:
        k, first, n = chunk
        future = executor.submit(fn, np.random.SeedSequence(seed, spawn_key=(k,)), first, n, *args)
        futures[future] = chunk
        future.add_done_callback(done.put)
        waiting += 1
        while waiting and not done.empty():  # a serial executor's chunk is done already
            collect(done.get())
            waiting -= 1
    for _ in range(waiting):
        collect(done.get())
    return lost


def concatenate_chunks(results: Sequence) -> np.ndarray | dict[str, np.ndarray]:
    """Join chunk results along their first axis: a list of arrays into one array, a list
    of dicts of arrays (the same keys in each) into a dict of arrays."""
    if not isinstance(results, Sequence) or isinstance(results, (str, bytes)):
        raise TypeError(f"results must be a list of chunk results; found {type(results).__name__}")
    if not results:
        raise ValueError("results must hold at least one chunk result; found none")
    if not isinstance(results[0], dict):
        return np.concatenate(results)
    keys = list(results[0])
    for k, result in enumerate(results):
        if not isinstance(result, dict) or list(result) != keys:
            found = list(result) if isinstance(result, dict) else type(result).__name__
            raise ValueError(f"chunk {k} result has keys {found}; expected {keys} (chunk 0's)")
    return {key: np.concatenate([result[key] for result in results]) for key in keys}


__all__ = [
    "DASK_SCHEMES",
    "EXECUTOR_SPECS",
    "START_METHOD",
    "ChunkError",
    "ProcessPool",
    "SerialExecutor",
    "concatenate_chunks",
    "make_executor",
    "run_chunks",
]
