"""What the tuner's processes need of their runtime, kept apart from the methods: torch's
thread count beside the workers, JAX's compiled programs kept on disk and released from
memory after NUTS, and workers that die with their parent."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

from twin_cosim.twin.fmu.locations import user_cache_dir


@contextlib.contextmanager
def torch_threads(workers_here: int) -> Iterator[int]:
    """torch's intra-op threads for fits and proposals made beside ``workers_here``
    simulations on this machine: the cores they leave, at least one. torch's OpenMP
    threads spin-wait for each other: with both cores held by workers, a MAP-SAAS
    proposal at 300 points took 4.3 s of CPU on two threads against 1.0 s on one
    (bench/README.md). Restores the previous count on exit."""
    import torch

    # GPyTorch's interpolation builds sparse tensors of its own, valid by construction;
    # said explicitly, torch stops warning once per process that the checks are off.
    torch.sparse.check_sparse_tensor_invariants.disable()
    before = torch.get_num_threads()
    threads = max(1, (os.cpu_count() or 1) - workers_here)
    torch.set_num_threads(threads)
    try:
        yield threads
    finally:
        torch.set_num_threads(before)


# JAX's on-disk cache of compiled programs, beside the FMU's user cache. NUTS's set-up
# compiles a few hundred small programs (~35 ms each) that are the same in every fit of
# the same size: kept, a second fit skips most of that (bench/README.md). Bounded: JAX
# evicts the least recently used beyond this.
JAX_CACHE_MAX_BYTES = 512 * 2**20


def use_jax_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at ``$JAX_COMPILATION_CACHE_DIR``, else
    ``<user cache>/twin-cosim/jax``, caching every program however quick to compile.
    Call before the first JAX computation; returns the folder, or None where the user
    turned the cache off (``JAX_ENABLE_COMPILATION_CACHE=false``). A cached program is
    the one a compile would give: results do not change. JAX's C++ side warns of every
    program read back ("Assume version compatibility"): where JAX is not loaded yet,
    its log is set to errors, unless ``TF_CPP_MIN_LOG_LEVEL`` says otherwise."""
    import sys

    if "jax" not in sys.modules:
        os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    import jax

    if not jax.config.jax_enable_compilation_cache:
        return None
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(user_cache_dir() / "jax")
    wanted = {
        "jax_compilation_cache_dir": folder,
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
        "jax_compilation_cache_max_size": JAX_CACHE_MAX_BYTES,
    }
    for name, value in wanted.items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)
    return Path(folder)


def release_jax_programs() -> None:
    """Drop JAX's compiled programs after a NUTS run. NumPyro traces the SAAS model with
    the training data as constants of a new function each fit, so nothing compiled is
    ever reused, and JAX keeps it all: ~200 MB a fit, which took one long process of Ax
    SAASBO proposals to an LLVM "Cannot allocate memory" after ~70 (bench/README.md).
    Clearing them left the fit time as it was (measured, 16 fits)."""
    import sys

    if "jax" in sys.modules:
        sys.modules["jax"].clear_caches()


PR_SET_PDEATHSIG = 1  # linux/prctl.h
PARENT_POLL_S = 0.5  # where prctl is missing: how often a worker looks for its parent


def die_with_parent() -> None:
    """In a worker process: end it when its parent dies. A parent killed outright
    (``kill -9``) runs no shutdown, and its workers (and multiprocessing's resource
    tracker, which waits for them) would run on as orphans for minutes. On Linux the
    kernel sends SIGKILL (``prctl(PR_SET_PDEATHSIG)``); elsewhere a daemon thread
    watches the parent's pid."""
    import ctypes
    import sys
    import threading

    parent = mp.parent_process()
    ppid = parent.pid if parent is not None else os.getppid()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                if os.getppid() != ppid:  # the parent died before prctl took effect
                    os._exit(1)
                return

    def watch() -> None:
        while os.getppid() == ppid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
