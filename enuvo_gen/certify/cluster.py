"""Where the batches run: in this process (one worker), a dask LocalCluster on this machine, or a user's cluster.

Dask (``dask.distributed``, the optional extra ``certify``) is imported only here and only for more than one local
worker or ``--scheduler``. A LocalCluster has one single-threaded worker process per requested worker (each runs
one example at a time, so one per core). The run's configuration (the program's sources, the conditions, the
sampling plan) is scattered to every worker once; each batch is one task, retried by the scheduler (up to
RETRIES times) when its worker is lost, with the same result (seeded per sample). Interrupted (Ctrl-C), the
futures are cancelled and a local cluster shut down before the interrupt goes on.
"""
import logging
import math
import re
import signal
import uuid
from typing import Any, Callable, Sequence

from ..errors import UsageError
from .runner import BatchResult, RunConfig, run_batch

__all__ = ["RETRIES", "MAX_BATCH", "SCHEDULER_PATTERN", "batches", "check_scheduler", "run_batches"]

#: Times the scheduler reruns a batch whose worker was lost.
RETRIES = 3
#: Most samples per batch; the batches are about 8 per worker, so progress is seen and the last ones balance.
MAX_BATCH = 32
#: What --scheduler accepts: a dask scheduler's address.
SCHEDULER_PATTERN = re.compile(r"(tcp|tls|ws|wss)://[A-Za-z0-9._\-\[\]:]+:[0-9]{1,5}")
#: Seconds to wait for a user's scheduler to answer.
CONNECT_TIMEOUT_S = 10


def batches(indices: Sequence[int], workers: int) -> list[tuple[int, ...]]:
    """``indices`` cut into consecutive batches: about 8 per worker, at most MAX_BATCH samples each."""
    size = max(1, min(MAX_BATCH, math.ceil(len(indices) / (8 * workers))))
    return [tuple(indices[i:i + size]) for i in range(0, len(indices), size)]


def check_scheduler(address: str) -> str:
    """``address`` when it is a dask scheduler's (tcp://HOST:PORT), else UsageError."""
    if not SCHEDULER_PATTERN.fullmatch(address) or not 0 < int(address.rsplit(":", 1)[1]) < 65536:
        raise UsageError(f"--scheduler {address!r}: expected a dask scheduler's address tcp://HOST:PORT "
                         f"(what `dask scheduler` prints)")
    return address


def _local_cluster(local_cluster: Any, workers: int) -> Any:
    """A LocalCluster of ``workers`` single-threaded processes that ignore SIGINT: Ctrl-C in a terminal reaches
    the whole process group, and only this process acts on it (cancels, shuts the cluster down); the workers would
    otherwise print their own KeyboardInterrupt tracebacks. (A started process keeps an ignored SIGINT, and Python
    leaves it ignored.) The dashboard takes a free port, never a warning about 8787 being taken."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:      # not the main thread: leave the handlers alone
        previous = None
    try:
        return local_cluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                             silence_logs=logging.CRITICAL)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def run_batches(config: RunConfig, indices: Sequence[int], workers: int, scheduler: str | None,
                done: Callable[[BatchResult], None]) -> list[BatchResult]:
    """Every sample of ``indices``, ``done`` called after each batch (in the order they finish); the batches in
    index order."""
    chunks = batches(indices, workers)
    if scheduler is None and workers == 1:
        out = []
        for chunk in chunks:
            out.append(run_batch(config, chunk))
            done(out[-1])
        return out
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise UsageError("more than one worker needs dask.distributed: pip install 'enuvo-gen[certify]' "
                         "(or run with --workers 1)") from None
    cluster = _local_cluster(LocalCluster, workers) if scheduler is None else None
    try:
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot reach the scheduler ({exc.__class__.__name__})") \
                from None
        futures = []
        try:
            shared = client.scatter(config, broadcast=True, hash=False)
            run = uuid.uuid4().hex[:12]     # this run's tasks, apart from another run's on the same cluster
            futures = [client.submit(run_batch, shared, chunk, key=f"certify-{run}-{chunk[0]}-{chunk[-1]}",
                                     retries=RETRIES, pure=False) for chunk in chunks]
            by_first = {}
            for future in as_completed(futures):
                result = future.result()
                by_first[result.samples[0].index] = result
                done(result)
            return [by_first[chunk[0]] for chunk in chunks]
        except BaseException:
            client.cancel(futures)
            raise
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
