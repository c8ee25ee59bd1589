"""Run Monte Carlo jobs on a Dask distributed cluster (``ehopt montecarlo --scheduler ADDRESS``).

Optional dependency: ``pip install "ehopt[dask]"``. Each job is one call of the job function
the caller passes (:func:`ehopt.robust.montecarlo.run_job`: passed, not imported, so that this
module stays below montecarlo.py); workers build (or load from their compile cache) the
batched simulator once and reuse it for every job they get.
"""

from __future__ import annotations

from ..errors import InputError

__all__ = ["run_jobs_dask"]


def _client(scheduler):
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - depends on the installation
        raise InputError("--scheduler", str(scheduler),
                         'an installed Dask (pip install "ehopt[dask]")') from None
    if isinstance(scheduler, Client):
        return scheduler, False
    try:
        return Client(scheduler, timeout="10s"), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError("--scheduler", str(scheduler),
                         f"the address of a running Dask scheduler ({exc})") from None


def run_jobs_dask(scheduler, run_job, spec, jobs, on_result=None):
    """Submit ``run_job(spec, job)`` for every job, collect results as they finish; returns
    ``(results, n_workers)``."""
    from distributed import as_completed

    client, owned = _client(scheduler)
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        spec_future = client.scatter(spec, broadcast=True)
        futures = [client.submit(run_job, spec_future, job, pure=False) for job in jobs]
        results = []
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            if on_result is not None:
                on_result(r)
        return results, n_workers
    finally:
        if owned:
            client.close()
