"""Where trials run: worker processes on this machine, or a Ray cluster.

Both offer ``submit(problem, x, fidelity) -> handle`` and ``wait(handles) -> done``,
returning ``(handle, metrics)`` for the finished ones. A worker that dies (a segfault
in a native library) fails only its trial; the pool is rebuilt.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os

from tuning.objective import run_trial


def _worker_init() -> None:
    # Each worker runs one simulation at a time: one thread per library.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


class LocalExecutor:
    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = self._new_pool()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=mp.get_context("spawn"), initializer=_worker_init
        )

    def submit(self, problem, x: list[float], fidelity: str):
        return self._pool.submit(run_trial, problem, x, fidelity)

    def wait(self, handles: list, timeout: float | None = None) -> list[tuple[object, dict]]:
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        out = []
        broken = False
        for h in done:
            try:
                out.append((h, h.result()))
            except cf.process.BrokenProcessPool:
                broken = True
                out.append((h, {"status": "failed", "reason": "worker process died", "wall": 0.0}))
        if broken:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
        return out

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class RayExecutor:
    """``address`` None starts a local Ray instance with ``workers`` CPUs; otherwise
    connects (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``)."""

    name = "ray"

    def __init__(self, workers: int, address: str | None = None) -> None:
        import ray

        self._ray = ray
        self._own = not ray.is_initialized()
        if self._own:
            kwargs = {"include_dashboard": False, "log_to_driver": False}
            if address is None:
                kwargs["num_cpus"] = workers
            ray.init(address=address, **kwargs)
        self._remote = ray.remote(num_cpus=1)(run_trial)
        self.workers = workers

    def submit(self, problem, x: list[float], fidelity: str):
        return self._remote.remote(problem, x, fidelity)

    def wait(self, handles: list, timeout: float | None = None) -> list[tuple[object, dict]]:
        ready, _ = self._ray.wait(list(handles), num_returns=1, timeout=timeout)
        out = []
        for h in ready:
            try:
                out.append((h, self._ray.get(h)))
            except Exception as e:
                out.append(
                    (h, {"status": "failed", "reason": f"ray: {e}".splitlines()[0], "wall": 0.0})
                )
        return out

    def shutdown(self) -> None:
        if self._own:
            self._ray.shutdown()


def make_executor(spec: str, workers: int):
    if spec == "local":
        return LocalExecutor(workers)
    if spec == "ray":
        return RayExecutor(workers)
    if spec.startswith("ray://") or spec.startswith("ray:"):
        address = spec if spec.startswith("ray://") else spec[len("ray:") :]
        return RayExecutor(workers, address)
    raise ValueError(f"unknown executor {spec!r}; use local, ray or ray://HOST:PORT")
