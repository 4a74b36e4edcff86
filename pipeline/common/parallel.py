"""Per-flight work in parallel through joblib: local worker processes, or a Dask cluster.

The ``parallel`` block of params.yaml says where the per-flight work of the simulate and ingest
stages runs (one :class:`ParallelConfig`); :func:`map_tasks` runs a function over a list of
tasks there and returns the results in the order of the tasks. The tasks are pure (data in,
data out), so the results do not depend on the backend or on ``n_jobs``.

- ``backend: local``: ``n_jobs`` loky worker processes on this machine (1: everything runs in
  this process, no pool; so does a single task). Each worker's numpy/BLAS (and torch, OpenMP)
  is kept to one thread, so ``n_jobs`` workers use ``n_jobs`` cores.
- ``backend: dask``: the tasks go to the Dask distributed cluster whose scheduler listens at
  ``scheduler_address`` (e.g. ``tcp://10.0.0.5:8786``); joblib's dask backend uses every worker
  thread the cluster has (``n_jobs`` is not used). The workers must run the same hexfdi and
  requirements (``pip install -r requirements.lock && pip install -e .`` there) and see the
  input files at the same absolute paths (a shared file system).
"""

from __future__ import annotations

import dataclasses
import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, TypeVar

from pipeline.common.errors import HexfdiError, ParamError

BACKENDS = ("local", "dask")
CONNECT_TIMEOUT_S = 10.0  # how long to wait for the Dask scheduler to answer

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class ParallelConfig:
    """Where per-flight work runs (params.yaml block ``parallel``).

    backend: "local" (worker processes on this machine) or "dask" (a Dask distributed cluster).
    n_jobs: local worker processes, at least 1 (1 = in this process, no pool); not used by dask,
        which runs on every worker thread of the cluster.
    scheduler_address: the Dask scheduler, e.g. "tcp://10.0.0.5:8786"; needed for dask,
        ignored by local.
    """

    backend: str = "local"
    n_jobs: int = 2
    scheduler_address: str | None = None

    def __post_init__(self) -> None:
        self.check()

    @classmethod
    def from_params(cls, block: Mapping[str, Any] | None) -> "ParallelConfig":
        """Build from params.yaml's ``parallel`` block (None or {}: the defaults). An unknown key
        or a bad value raises :class:`ParamError` naming ``parallel.<key>``."""
        if block is None:
            return cls()
        if not isinstance(block, Mapping):
            raise ParamError("parallel", f"must be a mapping, got {type(block).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(map(str, block)) - set(names))
        if unknown:
            raise ParamError(f"parallel.{unknown[0]}", f"unknown key (known: {', '.join(names)})")
        return cls(**{str(k): v for k, v in block.items()})

    def check(self) -> None:
        """Raise :class:`ParamError` naming ``parallel.<key>`` for a bad value."""
        if self.backend not in BACKENDS:
            raise ParamError("parallel.backend", f"must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        n = self.n_jobs
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ParamError("parallel.n_jobs", f"must be a whole number >= 1 (1 = no worker processes), got {n!r}")
        a = self.scheduler_address
        if a is not None and (not isinstance(a, str) or not a.strip() or any(c.isspace() for c in a)):
            raise ParamError("parallel.scheduler_address",
                             f"must be the Dask scheduler's address such as tcp://10.0.0.5:8786, or null; got {a!r}")
        if self.backend == "dask" and a is None:
            raise ParamError("parallel.scheduler_address",
                             "backend dask needs the scheduler's address, e.g. tcp://10.0.0.5:8786")

    def runs_here(self, n_tasks: int | None) -> bool:
        """True when :func:`map_tasks` runs ``n_tasks`` tasks (None: unknown) one after the other
        in this process: local with n_jobs 1, or a local run of at most one task."""
        return self.backend == "local" and (self.n_jobs == 1 or (n_tasks is not None and n_tasks <= 1))


def map_tasks(fn: Callable[[T], R], items: Iterable[T], cfg: ParallelConfig | None = None) -> list[R]:
    """``[fn(x) for x in items]``, run where ``cfg`` says; results in the order of ``items``.

    ``fn`` must be picklable (a module-level function, or a functools.partial of one) and pure:
    it gets everything through its argument and returns its result. None (or local n_jobs 1),
    and a local run of a single task, run in this process, consuming ``items`` lazily (so a
    tqdm bar around them shows the progress). An exception in a task is raised here.
    """
    n = len(items) if hasattr(items, "__len__") else None
    if cfg is None or n == 0 or cfg.runs_here(n):
        return [fn(x) for x in items]
    from joblib import Parallel, delayed, parallel_config

    if cfg.backend == "local":
        jobs = cfg.n_jobs if n is None else min(cfg.n_jobs, n)
        with parallel_config(backend="loky", n_jobs=jobs, inner_max_num_threads=1):
            return Parallel()(delayed(fn)(x) for x in items)
    with dask_client(cfg.scheduler_address) as client, parallel_config(backend="dask", client=client):
        try:
            return Parallel()(delayed(fn)(x) for x in items)
        except ModuleNotFoundError as exc:  # raised on a worker that lacks the package
            raise HexfdiError(f"a Dask worker at {cfg.scheduler_address} cannot import {exc.name!r}: install "
                              "hexfdi and its requirements in the workers' environment") from exc


@contextmanager
def dask_client(address: str) -> Iterator[Any]:
    """A ``distributed.Client`` connected to the scheduler at ``address``, closed afterwards (the
    cluster itself keeps running). Raises :class:`ParamError` naming
    ``parallel.scheduler_address`` when the scheduler cannot be reached in CONNECT_TIMEOUT_S."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise ParamError("parallel.backend", "dask needs the packages dask and distributed "
                                             "(pip install -r requirements.lock)") from exc
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ParamError("parallel.scheduler_address",
                         f"cannot reach a Dask scheduler at {address}: {type(exc).__name__}: {exc}") from exc
    try:
        yield client
    finally:
        client.close()


def in_root(path: str | os.PathLike, root: str | os.PathLike | None) -> Path:
    """``path`` itself when absolute or when ``root`` is None, else ``root / path``. Tasks that
    read files take the caller's working folder as ``root``: a worker process (or machine) may
    have another one."""
    p = Path(path)
    return p if root is None or p.is_absolute() else Path(root) / p
