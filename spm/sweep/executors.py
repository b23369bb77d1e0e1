"""Where samples run: a local process pool (:class:`PoolExecutor`, the default) or a Ray cluster
(:class:`RayExecutor`). Both hand every row back to ``on_result`` as its sample finishes; the
scheduling is the pool's or Ray's.

A worker that dies mid-sample (killed, out of memory, a crash in a simulator) is survived: the
pool is rebuilt and the samples it had not returned are submitted again; Ray retries the task by
itself (``max_retries``). A sample started :data:`MAX_ATTEMPTS` times without a result is
recorded as ``crashed``. Pool workers ignore SIGINT: Ctrl-C reaches the parent, which stops them
(an interrupted sample is not recorded, and runs again when the sweep is resumed).
"""

from __future__ import annotations

import signal
from collections.abc import Callable

from spm.sweep.sample import attempts_of, base_row, run_sample

MAX_ATTEMPTS = 3
OnResult = Callable[[dict], None]


def crashed_row(task: dict, attempts: int, why: str) -> dict:
    """The row of a sample whose worker died on every attempt."""
    row = base_row(task)
    row.update(status="crashed", reason=f"the worker died {attempts} times running this sample: {why}"[:500], exit_code=3, success=False, attempts=attempts, run_dir=f"runs/{task['id']}")
    return row


ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""One CPU per sample: numpy's BLAS single-threaded in a pool worker, as Ray sets it for a task of
one CPU (OpenCV's threads are set in :func:`~spm.sweep.sample.run_sample`). Set before numpy is
imported in the worker: a spawned worker has not imported it yet when its initializer runs."""


def _worker_init() -> None:
    """A pool worker: Ctrl-C is the parent's to handle; one thread per library; a session of its
    own. Linux shares the CPU between sessions first (``sched_autogroup``): in the parent's session
    all the workers together would get one session's share on a machine busy with other work, as
    if there were one worker; each in its own session gets what a separate job would (so do Ray's
    workers, which the raylet starts). The parent still ends them (``_stop``) and a worker whose
    parent is gone exits when its call queue closes."""
    import os

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(ONE_THREAD)
    try:
        os.setsid()
    except OSError:  # already a session leader (not for a spawned process); nothing to gain
        pass


class PoolExecutor:
    """``workers`` local processes (spawned, so no state of the parent is shared), one sample each
    at a time."""

    def __init__(self, workers: int):
        self.workers = workers
        self.slots = workers
        self.name = f"process pool of {workers}"

    def run(self, tasks: list[dict], on_result: OnResult) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool
        from pathlib import Path

        pending = {t["id"]: t for t in tasks}
        context = multiprocessing.get_context("spawn")
        while pending:
            pool = ProcessPoolExecutor(max_workers=min(self.workers, len(pending)), mp_context=context, initializer=_worker_init)
            futures = {pool.submit(run_sample, t): t for t in pending.values()}
            broken = None
            try:
                for future in as_completed(futures):
                    task = futures[future]
                    try:
                        row = future.result()
                    except BrokenProcessPool as exc:
                        broken = exc
                        break
                    pending.pop(task["id"], None)
                    on_result(row)
            except BaseException:
                _stop(pool)
                raise
            if broken is None:
                pool.shutdown(wait=True)
                continue
            for future, task in futures.items():  # those that finished before the pool broke
                if task["id"] in pending and future.done() and not future.cancelled() and future.exception() is None:
                    pending.pop(task["id"])
                    on_result(future.result())
            pool.shutdown(wait=True, cancel_futures=True)
            for task in list(pending.values()):
                started = len(attempts_of(Path(task["dir"]), task["id"]))
                if started >= MAX_ATTEMPTS:
                    pending.pop(task["id"])
                    on_result(crashed_row(task, started, "a pool worker process terminated abruptly"))


def _stop(pool) -> None:
    """Cancel what has not started and end the worker processes now."""
    pool.shutdown(wait=False, cancel_futures=True)
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14+
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.terminate()
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.join(timeout=5)


class RayExecutor:
    """Samples as Ray tasks on an existing cluster (``address``: ``auto``, ``HOST:PORT`` or
    ``ray://HOST:PORT``), each asking ``cpus`` CPUs and retried by Ray when its worker dies. The
    sweep folder must be at the same path on every node (a shared file system) and spm-automation
    installed there."""

    def __init__(self, address: str, cpus: float):
        self.address = address
        self.cpus = cpus
        self.slots = 1
        self.name = f"Ray cluster at {address}"

    def connect(self) -> None:
        """Join the cluster; a :class:`~spm.sweep.campaign.SweepError` if it cannot be reached (a
        ``HOST:PORT`` where nothing listens is found out in 5 s: Ray itself would wait minutes)."""
        import logging
        import socket

        import ray

        from spm.sweep.campaign import SweepError

        host, sep, port = self.address.rpartition(":")
        if sep and host and port.isdigit() and "://" not in self.address:
            try:
                socket.create_connection((host, int(port)), timeout=5).close()
            except OSError as exc:
                raise SweepError(f"--ray {self.address}: nothing answers there ({exc.strerror or exc}); start the head with `ray start --head --port {port}`") from None
        try:
            ray.init(address=self.address, log_to_driver=False, logging_level=logging.WARNING, configure_logging=True)
        except Exception as exc:  # noqa: BLE001 - Ray raises several kinds (ConnectionError, AuthenticationError, ...)
            raise SweepError(f"--ray {self.address}: cannot join the Ray cluster: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
        total = ray.cluster_resources().get("CPU", 1.0)
        self.slots = max(1, int(total // self.cpus))
        self.name = f"Ray cluster at {self.address} ({total:g} CPUs)"

    def run(self, tasks: list[dict], on_result: OnResult) -> None:
        import ray
        from ray.exceptions import RayError, RayTaskError

        if not ray.is_initialized():
            self.connect()
        remote = ray.remote(run_sample).options(num_cpus=self.cpus, max_retries=MAX_ATTEMPTS - 1, retry_exceptions=False)
        refs = {remote.remote(t): t for t in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        row = ray.get(ref)
                    except RayTaskError:
                        raise  # run_sample raised: a bug in spm, not a dead worker
                    except RayError as exc:
                        from pathlib import Path

                        started = max(len(attempts_of(Path(task["dir"]), task["id"])), 1)
                        row = crashed_row(task, started, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
                    on_result(row)
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
        finally:
            ray.shutdown()
