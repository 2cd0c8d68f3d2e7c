"""Where independent jobs run: a process pool on this machine (the default, nothing to install) or Ray tasks on a
local instance or a cluster (``pip install -e ".[ray]"``).

The sweep's pretraining jobs and cells and the finetuning curves' runs go through ``job_runner``. Both backends
yield each job's result as it finishes, so callers log finished work at once and a restarted driver resumes from
that log; Ray also reruns a task whose worker died (``max_retries``). Jobs are module-level functions of picklable
arguments. On a cluster every node needs this package installed and the work folders on a shared filesystem: jobs
read datasets and write checkpoints under the paths they are given.
"""

from __future__ import annotations

import collections
import importlib
import multiprocessing as mp
import os
import queue as queue_module
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any, Protocol

BACKENDS = ("process", "ray")
DEFAULT_WORKERS = 2  # the sweep's and the tuning's processes (the CPUs of a local Ray instance)
RAY_MAX_RETRIES = 3  # a task whose worker process or node is lost runs again, up to this many times
# Ray renices its workers to 15 by default, so beside any other busy process (a second pytest worker, another job)
# its tasks get a few percent of a core; the local instance's workers run at the pool's priority (docs/scaling.md)
LOCAL_RAY_SYSTEM_CONFIG = {"worker_niceness": 0}


class StepCounts(Protocol):
    """Slots of progress counts: each job writes its own slot, the driver reads the sum."""

    def set(self, slot: int, value: int) -> None: ...

    def total(self) -> int: ...


class JobRunner(Protocol):
    steps: StepCounts

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        """``fn(item)`` for every item, yielded in the order they finish."""
        ...

    def map_then(self, fn: Callable[[Any], Any], items: Iterable[Any],
                 then: Callable[[Any], Iterable[Any]]) -> Iterator[Any]:
        """``map``, where each finished result may start more jobs: ``then(result)``'s items are submitted before
        the result is yielded (a sweep's cells once their checkpoint is trained)."""
        ...


# ------------------------------------------------------------------------------------------ process pool
_FORKED: dict[int, Any] = {}  # counters made before the pool forks, found by key in the workers


def _forked_counts(key: int) -> _ForkedCounts:
    return _FORKED[key]


class _ForkedCounts:
    """A shared array inherited by forked workers; it pickles to its key, so it can travel in a job's arguments."""

    def __init__(self, slots: int):
        self.key = max(_FORKED, default=0) + 1
        self.array = mp.get_context("fork").Array("q", max(slots, 1), lock=False)  # one writer per slot
        _FORKED[self.key] = self

    def __reduce__(self):
        return _forked_counts, (self.key,)

    def set(self, slot: int, value: int) -> None:
        self.array[slot] = value

    def total(self) -> int:
        return int(sum(self.array))


class _ProcessRunner:
    """A fork pool (workers inherit the loaded modules), or the calling process itself for one worker."""

    def __init__(self, workers: int, slots: int):
        self.steps = _ForkedCounts(slots)
        self.pool = mp.get_context("fork").Pool(workers) if workers > 1 else None

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        return self.map_then(fn, items, lambda _: ())

    def map_then(self, fn: Callable[[Any], Any], items: Iterable[Any],
                 then: Callable[[Any], Iterable[Any]]) -> Iterator[Any]:
        if self.pool is None:  # one worker: first in, first run
            queue = collections.deque(items)
            while queue:
                result = fn(queue.popleft())
                queue.extend(then(result))
                yield result
            return
        finished: queue_module.SimpleQueue = queue_module.SimpleQueue()  # (ok, result or error), as jobs end
        pending = 0

        def submit(item: Any) -> None:
            nonlocal pending
            self.pool.apply_async(fn, (item,), callback=lambda r: finished.put((True, r)),
                                  error_callback=lambda e: finished.put((False, e)))
            pending += 1

        for item in items:
            submit(item)
        while pending:
            ok, result = finished.get()
            pending -= 1
            if not ok:
                raise result
            for item in then(result):
                submit(item)
            yield result

    def close(self, failed: bool) -> None:
        if self.pool is not None:
            self.pool.terminate() if failed else self.pool.close()
            self.pool.join()
        _FORKED.pop(self.steps.key, None)


# ------------------------------------------------------------------------------------------ Ray
class _RayRunner:
    """Ray tasks of one CPU each, on the cluster at ``address`` or on a local instance of ``workers`` CPUs that
    this runner starts and stops."""

    def __init__(self, workers: int, slots: int, address: str | None):
        ray = _import_ray()
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            init_ray(ray, workers, address)

        @ray.remote(num_cpus=0)
        class Counts:
            def __init__(self, n: int):
                self.values = [0] * n

            def set(self, slot: int, value: int) -> None:
                self.values[slot] = value

            def total(self) -> int:
                return sum(self.values)

        # the counter actor takes a worker process of its own: only made when jobs report into it
        self.steps = _RayCounts(Counts.remote(slots), ray) if slots else _NoCounts()

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        return self.map_then(fn, items, lambda _: ())

    def map_then(self, fn: Callable[[Any], Any], items: Iterable[Any],
                 then: Callable[[Any], Iterable[Any]]) -> Iterator[Any]:
        remote = self.ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES)(fn)
        pending = [remote.remote(item) for item in items]
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            result = self.ray.get(done[0])
            pending += [remote.remote(item) for item in then(result)]
            yield result

    def close(self, failed: bool) -> None:
        if self.started:
            self.ray.shutdown()


class _RayCounts:
    """Counts held by a Ray actor: a job's ``set`` is fire-and-forget and sent at most every ``EVERY_S`` seconds (a
    remote call per training step would cost more CPU than the progress bar is worth); the driver's ``total`` waits."""

    EVERY_S = 0.25

    def __init__(self, actor: Any, ray: Any):
        self.actor = actor
        self._ray = ray
        self._sent = 0.0

    def __reduce__(self):
        return _ray_counts, (self.actor,)

    def set(self, slot: int, value: int) -> None:
        now = time.monotonic()
        if now - self._sent >= self.EVERY_S:
            self._sent = now
            self.actor.set.remote(slot, value)

    def total(self) -> int:
        return int(self._ray.get(self.actor.total.remote()))


class _NoCounts:
    """For a runner made with no slots."""

    def set(self, slot: int, value: int) -> None:
        raise IndexError(f"slot {slot}: this runner was made with no progress slots")

    def total(self) -> int:
        return 0


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise ImportError('backend="ray" needs Ray: pip install -e ".[ray]"') from e
    return ray


def cluster_address(address: str | None) -> str | None:
    """The cluster a Ray backend joins: ``address`` where given, else ``RAY_ADDRESS`` (which ``ray job submit`` sets
    for the commands it runs), else None: a private local instance."""
    return address or os.environ.get("RAY_ADDRESS") or None


def init_ray(ray: Any, workers: int, address: str | None, runtime_env: dict | None = None) -> None:
    """Join the cluster at ``cluster_address(address)``, or start a private local instance of ``workers`` CPUs (what
    the sweep's Ray backend and the backend benchmark both use); ``runtime_env`` goes to ``ray.init`` as given."""
    address = cluster_address(address)
    if address:
        ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
    else:  # "local": a new instance on the loopback interface, sized like the process pool, even where `ray start`
        # left one running (ray.init would otherwise join that one and refuse num_cpus)
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
                 _node_ip_address="127.0.0.1", _system_config=LOCAL_RAY_SYSTEM_CONFIG, runtime_env=runtime_env)


def _ray_counts(actor: Any) -> _RayCounts:
    import ray

    return _RayCounts(actor, ray)


@contextmanager
def counted_bar(runner: JobRunner, total: int, desc: str, unit: str, progress: bool) -> Iterator[StepCounts | None]:
    """A progress bar of what a runner's jobs report into its counts (training steps, episodes written), read
    twice a second while the block runs; yields the counts to hand the jobs, or None without a bar (under Ray the
    counts take an actor, a process of its own)."""
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, disable=not progress)
    done = threading.Event()

    def show() -> None:
        while not done.wait(0.5):
            bar.update(runner.steps.total() - bar.n)

    watcher = threading.Thread(target=show, daemon=True)
    watcher.start()
    finished = False
    try:
        yield runner.steps if progress else None
        finished = True
    finally:
        done.set()
        watcher.join()
        # every job done: the whole bar (Ray's counts arrive throttled, so the last ones may be unsent)
        bar.update((bar.total if finished else max(runner.steps.total(), bar.n)) - bar.n)
        bar.close()


def in_index_order(results: Iterable[tuple[int, Any]], start: int = 0) -> Iterator[tuple[int, Any]]:
    """(index, value) pairs that arrive in any order (a runner's ``map`` finishes jobs as they end), yielded in index
    order from ``start``: each waits until those before it have come. A gap left at the end is an error naming it."""
    waiting: dict[int, Any] = {}
    turn = start
    for index, value in results:
        if index < turn or index in waiting:
            raise ValueError(f"result {index} arrived twice")
        waiting[index] = value
        while turn in waiting:
            yield turn, waiting.pop(turn)
            turn += 1
    if waiting:
        raise ValueError(f"results {sorted(waiting)} arrived, but result {turn} never did")


# ------------------------------------------------------------------------------------------ the one entry point
def check_backend(backend: str, workers: int) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} must be one of {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers={workers} must be >= 1")


def _import_modules(names: tuple[str, ...]) -> None:
    for name in names:
        importlib.import_module(name)


def warm_workers(ray: Any, modules: str | tuple[str, ...], count: int) -> list[Any]:
    """Start ``count`` Ray worker processes importing ``modules`` now, without waiting for them. Ray reuses a job's
    workers, so the jobs that come later find them loaded: a caller that starts Ray before its own imports (the
    command line does) overlaps the workers' imports with them. Returns the tasks' refs."""
    names = (modules,) if isinstance(modules, str) else tuple(modules)
    remote = ray.remote(num_cpus=1)(_import_modules)
    return [remote.remote(names) for _ in range(count)]


@contextmanager
def backend_session(backend: str = "process", workers: int = DEFAULT_WORKERS, address: str | None = None,
                    warm: str | tuple[str, ...] | None = None) -> Iterator[None]:
    """Keeps one Ray connection (or local instance) up across a pipeline's batches of jobs, since starting one costs
    seconds; runners inside reuse it. ``warm`` names the jobs' modules for every CPU's worker to import at once
    (``warm_workers``). Nothing to do for the process pool."""
    check_backend(backend, workers)
    if backend != "ray":
        yield
        return
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        init_ray(ray, workers, address)
    if warm:
        joined = cluster_address(address) is not None
        warm_workers(ray, warm, int(ray.cluster_resources().get("CPU", workers)) if joined else workers)
    try:
        yield
    finally:
        if started:
            ray.shutdown()


# what a job raises for bad input, raised again as itself where it ran on a Ray worker (Ray wraps it with the worker's
# traceback, which the command line would print in full)
USER_ERRORS = (ValueError, FileNotFoundError, FileExistsError)


def run_on_worker(backend: str, workers: int, address: str | None, fn: Callable[[Any], Any], arg: Any) -> Any:
    """``fn(arg)`` where the jobs run: in this process for the pool (whose workers fork from it, so it holds their
    imports anyway), as one Ray task otherwise, so that a Ray driver needs none of the modules that only jobs
    import. Call it inside ``backend_session``, or each call starts and stops a local instance."""
    if backend != "ray":
        return fn(arg)
    with job_runner("ray", workers, address) as runner:
        try:
            return next(iter(runner.map(fn, [arg])))
        except Exception as e:
            cause = getattr(e, "cause", None)  # ray.exceptions.RayTaskError: the job's own exception
            if isinstance(cause, USER_ERRORS):
                raise cause from e
            raise


@contextmanager
def job_runner(backend: str = "process", workers: int = 2, address: str | None = None,
               slots: int = 0) -> Iterator[JobRunner]:
    """A runner for one batch of jobs; ``slots`` progress counters are made for jobs to report steps into.
    ``address`` (Ray only) joins a running cluster, e.g. ``"auto"`` or ``"ray://head:10001"``."""
    check_backend(backend, workers)
    runner = _ProcessRunner(workers, slots) if backend == "process" else _RayRunner(workers, slots, address)
    failed = True
    try:
        yield runner
        failed = False
    finally:
        runner.close(failed)
