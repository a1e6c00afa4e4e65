"""Running independent trials in parallel: in-process, over local processes, or as Ray tasks.

``map_jobs(fn, jobs)`` returns ``[fn(j) for j in jobs]`` in the jobs' order, however they ran:

- ``ray=None, workers=1``: in this process, one after the other;
- ``ray=None, workers=N``: N spawned processes (``fn`` must be importable, jobs picklable);
- ``isolate=True``: every job in a spawned process of its own, at most ``workers`` at once, so that a job
  whose process dies (a C++ abort in Drake, the OOM killer) costs only itself: its result is
  ``on_crash(job, exitcode)`` and the other jobs go on (a process pool would break and lose them all);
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
             on_result: Callable[[int, object], None] | None = None, isolate: bool = False,
             on_crash: Callable[[object, int], object] | None = None) -> list:
    from tqdm import tqdm

    jobs = list(jobs)
    results: list = [None] * len(jobs)
    bar = tqdm(total=len(jobs), unit=unit, desc=desc, file=sys.stderr, disable=not progress)
    done = _Done(results, bar, on_result)
    try:
        if ray:
            _map_ray(fn, jobs, done, ray, workers)
        elif isolate:
            _map_isolated(fn, jobs, done, max(1, min(workers or os.cpu_count() or 1, len(jobs))), on_crash)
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


def _run_isolated(fn, job, conn) -> None:
    try:
        conn.send((True, fn(job)))
    except BaseException as e:  # noqa: BLE001 - handed to the parent, which raises it
        conn.send((False, e))
    finally:
        conn.close()


def _exit_text(code: int | None) -> str:
    import signal

    if code is not None and code < 0:
        try:
            return f"exit code {code} ({signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"exit code {code}"


def _map_isolated(fn, jobs, done_cb: _Done, n: int, on_crash) -> None:
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    pending = list(enumerate(jobs))
    running: dict = {}  # job index -> (process, receiving end)
    try:
        while pending or running:
            while pending and len(running) < n:
                i, job = pending.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_run_isolated, args=(fn, job, send), daemon=True)
                proc.start()
                send.close()
                running[i] = (proc, recv)
            wait([r for _, r in running.values()] + [p.sentinel for p, _ in running.values()], timeout=5.0)
            for i, (proc, recv) in list(running.items()):
                got = None
                if recv.poll():
                    try:
                        got = recv.recv()
                    except EOFError:
                        got = None
                elif proc.is_alive():
                    continue
                proc.join()
                recv.close()
                del running[i]
                if got is None:
                    if on_crash is None:
                        raise H2AError(f"job {i} ({jobs[i]!r}): its process died, {_exit_text(proc.exitcode)}")
                    done_cb(i, on_crash(jobs[i], proc.exitcode))
                elif got[0]:
                    done_cb(i, got[1])
                else:
                    raise got[1]
    finally:
        for proc, recv in running.values():
            proc.kill()
            proc.join()
            recv.close()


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
