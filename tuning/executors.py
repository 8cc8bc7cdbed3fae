"""Where trials run: worker processes on this machine, or a Ray cluster.

Both offer ``submit(fn, *args) -> handle`` (``fn`` a module-level function that never
raises: a study's ``objective.run_trial``, a robustness check's run) and ``wait(handles)
-> done``, returning ``(handle, result)`` for the finished ones, and are context managers
that shut down on exit. Where a worker is lost, the result is ``died(reason)`` (default:
a failed trial's metrics). ``parse_executor`` checks a spec (``local``, ``ray``, ``ray://HOST:PORT``)
before anything is started or written.

A local worker that dies (a segfault in a native library, a SIGKILL) fails only the job
it was running: the pool is rebuilt and the jobs that were running beside it, whose
workers the broken pool terminated, are submitted again.

Ray: ``ray`` starts a local instance with ``workers`` CPUs; ``ray://HOST:PORT`` joins a
cluster through Ray Client (the ``ray[client]`` extra, and a cluster started with
``--ray-client-server-port``). The cluster's workers must be able to import this
package (install it there, or start the cluster with this checkout on ``PYTHONPATH``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib.util
import itertools
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from twin_cosim.tuning.runtime import die_with_parent
from twin_cosim.twin.outcome import InputError

EXECUTOR_SPECS = "local, ray or ray://HOST:PORT"
JOIN_ATTEMPTS, JOIN_RETRY_S = 3, 2.0  # joining a cluster through Ray Client
# Local worker processes run below the process that drives them (Ray runs its own at
# nice 15). A study's driver fits and proposes beside its workers, and each BO trial
# waits on its proposal: with no core to spare (two workers, two cores) the driver at
# the workers' priority got a third of the CPU and set the pace (bench/README.md, "A
# default `tune`: the driver's pace").
WORKER_NICENESS = 5  # added to the driver's (at most 19)


@dataclass(frozen=True)
class ExecutorSpec:
    kind: str  # "local" or "ray"
    address: str | None = None  # ray only: None starts a local instance


def parse_executor(spec: str) -> ExecutorSpec:
    """The executor a spec names; InputError for anything else (nothing is started)."""
    if spec == "local":
        return ExecutorSpec("local")
    if spec == "ray":
        _require("ray", "the ray executor needs Ray: pip install 'ray[client]'")
        return ExecutorSpec("ray")
    if spec.startswith("ray://"):
        host, sep, port = spec[len("ray://") :].rpartition(":")
        if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
            raise InputError(
                f"executor {spec!r}: expected ray://HOST:PORT (e.g. ray://10.0.0.5:10001)"
            )
        _require("ray", f"executor {spec!r} needs Ray: pip install 'ray[client]'")
        _require("grpc", f"executor {spec!r} needs Ray Client: pip install 'ray[client]'")
        return ExecutorSpec("ray", spec)
    raise InputError(f"unknown executor {spec!r}; use {EXECUTOR_SPECS}")


def _require(module: str, message: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise InputError(message)


# -- local worker processes --------------------------------------------------------------
_started = None  # in a worker: the queue on which it says which job it runs
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _worker_init(started) -> None:
    global _started
    _started = started
    die_with_parent()
    with contextlib.suppress(OSError):  # a platform without priorities: run as is
        os.nice(WORKER_NICENESS)
    # Ctrl-C at a terminal reaches the whole process group: the parent handles it and
    # stops the workers; they must not die printing tracebacks.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Each worker runs one simulation at a time: one thread per library.
    for var in _THREAD_VARS:
        os.environ[var] = "1"


@contextlib.contextmanager
def _one_thread_per_library() -> Iterator[None]:
    """Spawned workers inherit the environment: libraries they load while unpickling
    their first job (before the initializer runs) start single-threaded too."""
    old = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update(dict.fromkeys(_THREAD_VARS, "1"))
    try:
        yield
    finally:
        for v, x in old.items():
            if x is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = x


def _run_reporting(token: int, fn: Callable, args: tuple) -> object:
    # A SimpleQueue writes before it returns (a Queue's feeder thread could still hold
    # the message when a SIGKILL lands, and the dead job would pass for not started).
    _started.put((token, os.getpid()))
    return fn(*args)


class LocalExecutor:
    """Worker processes (spawned). Handles are job tokens (ints): a job resubmitted
    after a broken pool keeps its token."""

    name = "local"

    def __init__(self, workers: int, died: Callable[[str], dict] | None = None) -> None:
        self.workers = workers
        self._died = died or _failed_trial
        self._ctx = mp.get_context("spawn")
        self._started = self._ctx.SimpleQueue()  # (token, pid) from a worker starting a job
        self._tokens = itertools.count()
        self._jobs: dict[int, tuple[cf.Future, tuple]] = {}  # token -> (future, args)
        self._pids: dict[int, int] = {}  # token -> pid of the worker that ran it
        self._retried: set[int] = set()  # tokens resubmitted once after a broken pool
        self._pool = self._new_pool()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        with _one_thread_per_library():
            return cf.ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=self._ctx,
                initializer=_worker_init,
                initargs=(self._started,),
            )

    def submit(self, fn: Callable, *args: object) -> int:
        token = next(self._tokens)
        self._start(token, (fn, args))
        return token

    def _start(self, token: int, job: tuple) -> None:
        with _one_thread_per_library():
            self._jobs[token] = (self._pool.submit(_run_reporting, token, *job), job)

    def wait(self, handles: list, timeout: float | None = None) -> list[tuple[object, dict]]:
        by_future = {self._jobs[t][0]: t for t in handles}
        done, _ = cf.wait(list(by_future), timeout=timeout, return_when=cf.FIRST_COMPLETED)
        self._read_started()  # read as they come, so that a long study never fills the pipe
        out, broken = [], []
        for future in done:
            token = by_future[future]
            try:
                out.append((token, future.result()))
                del self._jobs[token]
            except cf.process.BrokenProcessPool:
                broken.append(token)
        if broken:
            out += self._recover(broken)
        return out

    def _recover(self, broken: list[int]) -> list[tuple[int, dict]]:
        """Fail the jobs whose worker died; resubmit those the broken pool terminated."""
        processes = dict(self._pool._processes or {})  # pid -> Process (stdlib internals)
        self._pool.shutdown(wait=True, cancel_futures=True)  # terminates and joins them
        self._read_started()
        self._pool = self._new_pool()
        failed = []
        for token in broken:
            _, args = self._jobs.pop(token)
            proc = processes.get(self._pids.get(token, -1))
            code = proc.exitcode if proc is not None else None
            # Not started yet (no pid), or terminated by the broken pool: not its fault.
            innocent = proc is None or code == -signal.SIGTERM
            if innocent and token not in self._retried:
                self._retried.add(token)
                self._start(token, args)
            else:
                failed.append((token, self._died(_worker_died(code))))
        return failed

    def _read_started(self) -> None:
        while not self._started.empty():
            token, pid = self._started.get()
            self._pids[token] = pid

    def shutdown(self, stop_running: bool = False) -> None:
        """Cancel the jobs not started; with ``stop_running``, also end the running
        ones (their results are not wanted: the study stops), so that the process does
        not wait for them at exit."""
        if stop_running:
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                with contextlib.suppress(ProcessLookupError, OSError):
                    proc.terminate()
        # wait: a worker the pool is still spawning unpickles the started-queue; freed
        # under it, the new interpreter dies printing a FileNotFoundError traceback.
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.shutdown(stop_running=exc_type is not None)


def _worker_died(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        how = f"killed by {signal.Signals(-exitcode).name}"
    else:
        how = f"exit code {exitcode}" if exitcode is not None else "unknown cause"
    return f"worker process died ({how})"


def _failed_trial(reason: str) -> dict:
    """A trial whose worker was lost: failed, as its own error would have failed it."""
    return {"status": "failed", "outcome": "error", "reason": reason, "wall": 0.0}


def _call(fn: Callable, *args: object) -> object:
    return fn(*args)


# -- Ray ----------------------------------------------------------------------------------
class RayExecutor:
    """``address`` None starts a local Ray instance with ``workers`` CPUs; otherwise joins
    the cluster at ``address`` (``ray://HOST:PORT``)."""

    name = "ray"

    def __init__(
        self, workers: int, address: str | None = None, died: Callable[[str], dict] | None = None
    ) -> None:
        import ray

        self._ray = ray
        self._own = not ray.is_initialized()
        if self._own:
            kwargs = {"log_to_driver": False}
            if address is None:
                kwargs.update(num_cpus=workers, include_dashboard=False)
            for attempt in range(1, JOIN_ATTEMPTS + 1):
                try:
                    ray.init(address=address, **kwargs)
                    break
                except (ConnectionError, RuntimeError, TimeoutError) as e:
                    # Ray Client starts a server process per session; on a busy machine
                    # the first sessions can fail ("Initialization failure from server")
                    # while a later one works: a few tries for that failure only (a
                    # server that does not answer fails at once).
                    transient = "Initialization failure from server" in str(e)
                    if address is None or not transient or attempt == JOIN_ATTEMPTS:
                        tries = f" ({attempt} tries)" if attempt > 1 else ""
                        raise InputError(
                            f"cannot join the Ray cluster at {address}{tries}: "
                            f"{str(e).splitlines()[0]}"
                        ) from None
                    with contextlib.suppress(Exception):
                        ray.shutdown()  # whatever the failed session left
                    time.sleep(JOIN_RETRY_S)
        self._remote = ray.remote(num_cpus=1)(_call)
        self._died = died or _failed_trial
        self.workers = workers

    def submit(self, fn: Callable, *args: object):
        return self._remote.remote(fn, *args)

    def wait(self, handles: list, timeout: float | None = None) -> list[tuple[object, dict]]:
        ready, _ = self._ray.wait(list(handles), num_returns=1, timeout=timeout)
        out = []
        for h in ready:
            try:
                out.append((h, self._ray.get(h)))
            except Exception as e:
                out.append((h, self._died(f"ray: {e}".splitlines()[0])))
        return out

    def shutdown(self) -> None:
        if self._own:
            self._ray.shutdown()

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def make_executor(
    spec: str, workers: int, died: Callable[[str], dict] | None = None
) -> LocalExecutor | RayExecutor:
    """Start the executor a spec names (``parse_executor``); ``died``: the result of a
    job whose worker was lost, from the reason (default: a failed trial's metrics)."""
    parsed = parse_executor(spec)
    if parsed.kind == "local":
        return LocalExecutor(workers, died)
    return RayExecutor(workers, parsed.address, died)
