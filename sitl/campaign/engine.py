"""Where a campaign's runs execute: a local process pool, or a Dask distributed cluster.

Both are a ``concurrent.futures.Executor`` (Dask's ``Client.get_executor()``), so the campaign
code is the same for both: submit every run, then collect them as they complete. We use Dask
rather than a scheduler of our own: it already does a cluster's scheduling, retries, worker
loss and the dashboard, and a user's campaign that outgrows a machine runs on their cluster
unchanged (``--scheduler tcp://HOST:PORT``; its workers need tricopter-sitl installed).

Each worker process loads the JIT kernels once (the pool's initializer, a Dask worker plugin),
and ignores SIGINT, which the campaign's own process handles (Ctrl-C keeps the finished rows).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from tricopter_common.params import ParameterError, check_int, check_positive

LOCAL_SCHEDULER = "local"  # --scheduler local: a Dask LocalCluster on this machine's loopback


def cores() -> int:
    """The cores this process may run on (taskset/cgroups), not the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def init_worker() -> None:
    """A worker process: Ctrl-C is its campaign's to handle, and the kernels load once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from sitl.campaign.run import ensure_loaded

    ensure_loaded()


@dataclass
class Engine:
    executor: cf.Executor
    description: str
    workers: int

    def cancel(self) -> None:
        """Drop the runs not started (Ctrl-C); the running ones finish or are cancelled."""
        self.executor.shutdown(wait=False, cancel_futures=True)


@contextmanager
def open_engine(workers: int | None = None, scheduler: str | None = None,
                connect_timeout_s: float = 30.0) -> Iterator[Engine]:
    """The local pool (`workers` processes, default: every core this process may use), or Dask:
    the scheduler at `scheduler` (tcp://HOST:PORT), or a LocalCluster of `workers` processes on
    loopback with ``scheduler="local"``. Everything it started is stopped on exit."""
    if workers is not None:
        check_int("--workers", workers, lo=1, hi=4096)
    check_positive("--connect-timeout", connect_timeout_s, "s")
    if scheduler is None:
        n = workers or cores()
        ex = cf.ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                                    initializer=init_worker)
        try:
            yield Engine(ex, f"local process pool, {n} worker{'s' if n != 1 else ''}", n)
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # the [campaign] extra
        raise ParameterError("--scheduler needs Dask distributed: pip install 'tricopter-sitl[campaign]'") from exc
    cluster = None
    if scheduler == LOCAL_SCHEDULER:
        n = workers or cores()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=40)
        address = cluster.scheduler_address
    else:
        if workers is not None:
            raise ParameterError("--workers sizes the local pool or --scheduler local; a cluster at "
                                 f"{scheduler} has its own workers")
        if not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")):
            raise ParameterError(f"--scheduler: {scheduler!r} is not a Dask scheduler address (tcp://HOST:PORT) "
                                 f"or {LOCAL_SCHEDULER!r}")
        address = scheduler
    try:
        try:
            client = Client(address, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ParameterError(f"--scheduler: no Dask scheduler answered at {address} "
                                 f"within {connect_timeout_s:g} s ({exc})") from exc
        try:
            from sitl.campaign.dask_plugin import JitPlugin

            client.register_plugin(JitPlugin())
            n = len(client.nthreads())
            what = "Dask LocalCluster" if cluster is not None else "Dask cluster"
            ex = client.get_executor(pure=False)
            yield Engine(ex, f"{what} at {address}, {n} worker{'s' if n != 1 else ''}", n)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()

