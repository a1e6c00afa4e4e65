"""Running independent trials in parallel: in-process, over local processes, or as Ray tasks.

``map_jobs(fn, jobs)`` returns ``[fn(j) for j in jobs]`` in the jobs' order, however they ran:

- ``ray=None, workers=1``: in this process, one after the other;
- ``ray=None, workers=N``: N spawned processes (``fn`` must be importable, jobs picklable);
- ``ray="local"``: a Ray instance started here for this call, bound to 127.0.0.1 with no dashboard (what the
  tests use); ``ray="auto"`` or ``ray="ray://host:10001"`` / ``"host:6379"``: an existing cluster, so a
  paper-scale evaluation spreads over its machines. Ray is an optional extra (``pip install .[ray]``).
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

from h2a_drake.errors import H2AError


def map_jobs(fn: Callable, jobs: Sequence, *, workers: int | None = None, ray: str | None = None,
             desc: str = "jobs", progress: bool = True, unit: str = "job") -> list:
    from tqdm import tqdm

    jobs = list(jobs)
    results: list = [None] * len(jobs)
    bar = tqdm(total=len(jobs), unit=unit, desc=desc, file=sys.stderr, disable=not progress)
    try:
        if ray:
            _map_ray(fn, jobs, results, ray, workers, bar)
        elif (workers or os.cpu_count() or 1) == 1 or len(jobs) <= 1:
            for i, j in enumerate(jobs):
                results[i] = fn(j)
                bar.update(1)
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            n = min(workers or os.cpu_count() or 1, len(jobs))
            with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(fn, j): i for i, j in enumerate(jobs)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
    finally:
        bar.close()
    return results


def _map_ray(fn, jobs, results, address: str, workers: int | None, bar) -> None:
    try:
        import ray
    except ImportError:
        raise H2AError("--ray needs the optional extra: pip install 'h2a-drake[ray]'") from None
    started = not ray.is_initialized()
    if started:
        if address == "local":
            # Loopback only, no dashboard: nothing listens beyond this machine.
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False, configure_logging=False)
        else:
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise H2AError(f"cannot connect to the Ray cluster at {address!r}: {str(e).splitlines()[0]}") from None
    try:
        remote = ray.remote(fn)
        refs = {remote.remote(j): i for i, j in enumerate(jobs)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                results[refs[ref]] = ray.get(ref)
            bar.update(len(done))
    finally:
        if started:
            ray.shutdown()
