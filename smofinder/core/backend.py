"""Where parallel work runs: joblib's ``loky`` (worker processes),
``threading`` (threads of this process) or ``dask`` (joblib's Dask backend on
a ``dask.distributed`` cluster).

The same code runs on every backend: parsing and segmenting motions when
indexing (a ``joblib.Parallel``, :meth:`Backend.parallel`), and the query's
fan-out over shards (a ``concurrent.futures.Executor``, :meth:`Backend.executor`,
threads or loky processes; on Dask the shards are resident instead
(:class:`smofinder.Index` starts :mod:`smofinder.pipeline.resident`'s
hosts on the backend's :attr:`Backend.client`: each worker opens its share of
them once, from storage every worker can see, and a query ships only the clip).  ``dask`` connects to the
scheduler at ``scheduler`` (``tcp://host:8786``) or, without one, starts a
local cluster of ``jobs`` worker processes for the backend's lifetime.
``dask[distributed]`` is the optional extra ``smofinder[dask]``.
"""
from __future__ import annotations

from concurrent.futures import Executor, ThreadPoolExecutor
from typing import TYPE_CHECKING

from smofinder.core.constants import BACKENDS
from smofinder.core.errors import BackendError

if TYPE_CHECKING:
    from joblib import Parallel


class Backend:
    """A parallel backend: ``name`` (one of :data:`BACKENDS`), ``jobs``
    (workers for ``loky``/``threading`` and for a local Dask cluster) and the
    Dask ``scheduler`` address.  Use as a context manager (or :meth:`close`)
    so that a Dask client or local cluster is shut down."""

    def __init__(self, name: str = "loky", jobs: int = 2, scheduler: str | None = None):
        if name not in BACKENDS:
            raise BackendError(f"unknown backend {name!r} (choose from {', '.join(BACKENDS)})")
        if scheduler and name != "dask":
            raise BackendError(f"a scheduler address ({scheduler}) needs --backend dask, not {name}")
        self.name, self.jobs, self.scheduler = name, jobs, scheduler
        self._client = None

    def __repr__(self) -> str:
        return f"Backend({self.name!r}, jobs={self.jobs}, scheduler={self.scheduler!r})"

    @property
    def client(self):
        """The ``distributed.Client`` of the ``dask`` backend, connected on first use."""
        if self._client is None:
            try:
                from distributed import Client
            except ImportError:
                raise BackendError("the dask backend needs dask.distributed: pip install 'smofinder[dask]'") from None
            try:
                self._client = (Client(self.scheduler, set_as_default=False, timeout="20s") if self.scheduler else
                                Client(n_workers=self.jobs, threads_per_worker=1, processes=True,
                                       dashboard_address=None, set_as_default=False))
            except OSError as e:
                raise BackendError(f"cannot reach the Dask scheduler at {self.scheduler}: {e}") from None
        return self._client

    def parallel(self, **kwargs) -> Parallel:
        """A ``joblib.Parallel`` running on this backend (``kwargs`` as for ``Parallel``)."""
        from joblib import Parallel, parallel_config  # imported when used: a query needs no joblib

        if self.name == "dask":
            with parallel_config(backend="dask", client=self.client):
                return Parallel(n_jobs=-1, **kwargs)
        return Parallel(n_jobs=self.jobs, backend=self.name, **kwargs)

    def executor(self) -> Executor | None:
        """A new ``concurrent.futures.Executor`` on this backend, for the caller to shut
        down (``None``: one job, run in the caller's thread)."""
        if self.name == "dask":
            return self.client.get_executor()
        if self.jobs < 2:
            return None
        if self.name == "loky":
            from joblib.externals.loky import ProcessPoolExecutor

            return ProcessPoolExecutor(max_workers=self.jobs)
        return ThreadPoolExecutor(max_workers=self.jobs)

    def close(self) -> None:
        if self._client is not None:
            cluster = self._client.cluster
            self._client.close()
            if cluster is not None:
                cluster.close()
            self._client = None

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
