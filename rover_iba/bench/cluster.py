"""The benchmark's tasks on a Dask distributed cluster (``rover-iba-bench run --cluster URL``).

The same tasks as the process pool of :func:`rover_iba.bench.suite.execute` (one shortest-path
reference per world, one episode per run specification), sent to Dask's scheduler instead
(Dask distributed, https://distributed.dask.org: ``Client.submit`` and ``as_completed``). Every
task is a pure function of its arguments, and each episode is seeded by its own specification,
so the results are those of ``--jobs`` whatever the number of workers, their speed or the order
in which tasks finish (on workers with the same rover-iba, numpy and CPU architecture).

``URL`` is either

* ``tcp://HOST:PORT``: a running scheduler (``dask scheduler`` on one machine, ``dask worker
  tcp://HOST:PORT --nthreads 1`` on each of the others). Its workers must have this version of
  rover-iba installed; it is checked before anything is sent. Worlds and configs travel with the
  tasks, so the workers need no files.
* ``local:N``: a LocalCluster of N worker processes with one thread each (the planners are pure
  Python and numpy on small arrays: threads would only contend for the interpreter lock), bound
  to 127.0.0.1, without dashboards. It is for trying a sweep out and for tests; on one machine
  ``--jobs N`` does the same with less machinery.

Dask is optional (the ``cluster`` extra); it is imported only when ``--cluster`` is given.
"""

from __future__ import annotations

import os
import re
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import rover_iba
from rover_iba.errors import ConfigError

if TYPE_CHECKING:
    from distributed import Client

    from rover_iba.bench.suite import OptimalPath, RunOutput, RunSpec
    from rover_iba.world import World

SOURCE = "--cluster"
CONNECT_TIMEOUT_S = 30.0
_TCP = re.compile(r"^tcp://(?P<host>\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})$")
_LOCAL = re.compile(r"^local:(?P<n>\d+)$")
# Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536 (to hand freed memory back to
# the OS). Setting it also freezes glibc's mmap threshold at 128 KiB (mallopt(3)), so every
# larger numpy temporary, of which the ray caster makes several per step, becomes an mmap and
# munmap with fresh page faults: a 5-world sweep took 7.3 s of kernel time instead of 0.6 s and
# its episodes ran at about half speed (measured on this machine). None unsets it (Dask's
# documented way); the other variables the nanny sets are kept. The statistical profiler (a
# stack sample of the task thread every 10 ms) feeds only the dashboard, which a local cluster
# does not serve, so it is off as well. So is most of the timer traffic: the event-loop tick
# (every 20 ms, only to warn of a blocked loop), the system monitor (every 0.5 s, for the
# dashboard) and the memory monitor (every 0.1 s, for memory limits these workers never near)
# wake each process and take the interpreter lock from the task thread. Slower, they cut the
# CPU time of a 5-world local:2 sweep from 31 s to 24 s (the same sweep with --jobs 2: 18 s;
# measured on this machine, two runs each).
MALLOC_TRIM = "MALLOC_TRIM_THRESHOLD_"
LOCAL_WORKER_CONFIG: dict[str, Any] = {
    f"distributed.nanny.pre-spawn-environ.{MALLOC_TRIM}": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}
# An environment variable cannot unset it (Dask lower-cases the keys of DASK_* variables, so
# it would add a second key); a YAML file in the workers' Dask config can (tried with a
# scheduler and a worker on 127.0.0.1).
REMOTE_WORKER_ADVICE = (f"give the workers a Dask config file (e.g. ~/.config/dask/rover-iba.yaml) with"
                        f" distributed: nanny: pre-spawn-environ: {MALLOC_TRIM}: null"
                        " (docs/benchmarks.md, Sweeps and clusters)")


@dataclass(frozen=True)
class ClusterAddress:
    """A parsed ``--cluster`` value: a scheduler's address, or a local cluster's size."""

    scheduler: str | None   # tcp://HOST:PORT
    local_workers: int      # 0 unless local:N

    @property
    def is_local(self) -> bool:
        return self.scheduler is None


def parse_cluster(text: str) -> ClusterAddress:
    """``tcp://HOST:PORT`` or ``local:N``; anything else is a ConfigError saying which."""
    local = _LOCAL.match(text)
    if local:
        n = int(local["n"])
        if n < 1:
            raise ConfigError(SOURCE, text, "expected local:N with N at least 1")
        return ClusterAddress(None, n)
    tcp = _TCP.match(text)
    if tcp:
        if not 1 <= int(tcp["port"]) <= 65535:
            raise ConfigError(SOURCE, text, "expected a port from 1 to 65535")
        return ClusterAddress(text, 0)
    raise ConfigError(SOURCE, text, "expected a scheduler address tcp://HOST:PORT or local:N")


def _require_distributed() -> None:
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError(SOURCE, "dask", "needs Dask distributed: pip install 'rover-iba[cluster]'"
                          ) from None


def worker_probe() -> tuple[str, bool]:
    """Run on every worker before the sweep: the rover-iba it would run, and whether the
    allocator setting that halves its speed is in its environment."""
    return rover_iba.__version__, MALLOC_TRIM in os.environ


@contextmanager
def connect(address: ClusterAddress) -> Iterator[Client]:
    """A client of the scheduler, or of a local cluster that lives as long as the block."""
    _require_distributed()
    import dask.config
    from distributed import Client, LocalCluster

    if address.is_local:
        with (dask.config.set(LOCAL_WORKER_CONFIG),
              LocalCluster(n_workers=address.local_workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address="127.0.0.1:0",
                           worker_dashboard_address="127.0.0.1:0") as cluster,
              Client(cluster) as client):
            yield client
        return
    assert address.scheduler is not None
    try:
        client = Client(address.scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(SOURCE, address.scheduler, f"no scheduler answered: {exc}") from None
    with client:
        yield client


@dataclass(frozen=True)
class Workers:
    """What the probe found: worker threads in all, and advice for the user (or "")."""

    threads: int
    warning: str


def _check_workers(client: Client) -> Workers:
    """A ConfigError when there are no workers or one runs another rover-iba (or cannot
    import it)."""
    try:
        found: dict[str, Any] = client.run(worker_probe)
    except Exception as exc:  # a worker that cannot even unpickle the probe
        raise ConfigError(SOURCE, "workers", f"cannot run rover-iba: {exc!r}") from None
    if not found:
        raise ConfigError(SOURCE, "workers", "the scheduler has no workers")
    wrong = {w: v for w, (v, _) in found.items() if v != rover_iba.__version__}
    if wrong:
        worker, version = next(iter(wrong.items()))
        raise ConfigError(SOURCE, worker, f"runs rover-iba {version}, this is"
                          f" {rover_iba.__version__} (and {len(wrong) - 1} more differ)")
    slow = sum(1 for _, trim in found.values() if trim)
    warning = (f"{slow} of {len(found)} workers have {MALLOC_TRIM} set, which halves the"
               f" episodes' speed; {REMOTE_WORKER_ADVICE}") if slow else ""
    threads: dict[str, int] = client.nthreads()
    return Workers(sum(threads.values()), warning)


def execute_on_cluster(address: ClusterAddress, specs: Sequence[RunSpec], worlds: Sequence[World],
                       radius_m: float, on_optimal: Callable[[OptimalPath], None],
                       on_run: Callable[[RunSpec, RunOutput], None],
                       on_ready: Callable[[int, str], None] | None = None) -> None:
    """Submit every task, then hand each result to its callback as its future completes.

    ``on_ready`` is told the number of worker threads and any warning once the cluster is up
    and its workers checked. Keys carry a
    fresh prefix, so that two sweeps on one shared scheduler can never be handed each other's
    results (Dask deduplicates tasks by key).
    """
    from distributed import as_completed

    from rover_iba.bench.suite import OptimalPath, compute_optimal, execute_run

    with connect(address) as client:
        workers = _check_workers(client)
        if on_ready is not None:
            on_ready(workers.threads, workers.warning)
        prefix = f"rover-iba-{uuid.uuid4().hex[:12]}"
        by_index = {s.index: s for s in specs}
        futures: list[Any] = [client.submit(compute_optimal, w, radius_m, key=f"{prefix}-optimal-{i}")
                              for i, w in enumerate(worlds)]
        futures += [client.submit(execute_run, s, key=f"{prefix}-run-{s.index}") for s in specs]
        try:
            for future in as_completed(futures):
                value = future.result()
                future.release()  # the parent keeps the result; the cluster need not
                if isinstance(value, OptimalPath):
                    on_optimal(value)
                else:
                    on_run(by_index[value.spec_index], value)
        except BaseException:
            client.cancel(futures)
            raise
