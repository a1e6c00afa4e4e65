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
             desc: str = "jobs", progress: bool = True, unit: str = "job",
             on_result: Callable[[int, object], None] | None = None) -> list:
    from tqdm import tqdm

    jobs = list(jobs)
    results: list = [None] * len(jobs)
    bar = tqdm(total=len(jobs), unit=unit, desc=desc, file=sys.stderr, disable=not progress)
    done = _Done(results, bar, on_result)
    try:
        if ray:
            _map_ray(fn, jobs, done, ray, workers)
        elif (workers or os.cpu_count() or 1) == 1 or len(jobs) <= 1:
            for i, j in enumerate(jobs):
                done(i, fn(j))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            n = min(workers or os.cpu_count() or 1, len(jobs))
            with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(fn, j): i for i, j in enumerate(jobs)}
                for fut in as_completed(futures):
                    done(futures[fut], fut.result())
    finally:
        bar.close()
    return results


class _Done:
    """Stores job i's result, advances the bar, and tells ``on_result`` (e.g. to append it to a file), in
    completion order."""

    def __init__(self, results: list, bar, on_result):
        self.results, self.bar, self.on_result = results, bar, on_result

    def __call__(self, i: int, result) -> None:
        self.results[i] = result
        self.bar.update(1)
        if self.on_result is not None:
            self.on_result(i, result)


def _map_ray(fn, jobs, done_cb: _Done, address: str, workers: int | None) -> None:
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
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                done_cb(refs[ref], ray.get(ref))
    finally:
        if started:
            ray.shutdown()
