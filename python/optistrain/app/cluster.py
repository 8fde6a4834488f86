"""A Dask client for the command line's ``--scheduler``: the address of a running scheduler
(``tcp://host:8786``), or ``local:N`` for a cluster of N worker processes on this machine
(one thread each; the core runs one OpenMP thread per task)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager

from ..settings import SettingsError

__all__ = ["SchedulerError", "connect"]

LOCAL = re.compile(r"local:(\d+)")

# Seconds to wait for a scheduler before reporting that it cannot be reached.
CONNECT_TIMEOUT = 20


class SchedulerError(SettingsError):
    """A ``--scheduler`` that cannot be used (malformed, unreachable, or Dask missing)."""


@contextmanager
def connect(scheduler: str) -> Iterator:
    """A ``distributed.Client`` for `scheduler`, closed (with its local cluster) on exit."""
    try:
        from distributed import Client, LocalCluster  # optional dependency (optistrain[cluster])
    except ImportError:
        raise SchedulerError("--scheduler needs Dask's 'distributed' package: pip install 'optistrain[cluster]'") \
            from None
    local = LOCAL.fullmatch(scheduler.strip())
    if local:
        workers = int(local.group(1))
        if workers < 1:
            raise SchedulerError(f"--scheduler local:N needs N >= 1 worker processes, got {scheduler!r}")
        # ":0": the scheduler's HTTP routes on a free port (None would take 8787, perhaps another
        # cluster's; without bokeh there is no dashboard either way)
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
                Client(cluster) as client:
            yield client
        return
    if scheduler.startswith("local"):
        raise SchedulerError(f"--scheduler must be local:N (N worker processes) or a scheduler address "
                             f"such as tcp://host:8786, got {scheduler!r}")
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    with client:
        yield client
