"""Episodes filtered side by side in worker processes.

The trackers run step by step in Python on small matrices, so one episode keeps one core busy
and the benches' bisections (8 filter runs over the same tuning episodes, one after another)
leave the other cores idle.  `workers(n)` starts n processes for the calls inside it, and
`call_all` spreads independent calls over them.  Results come back in the order of the
calls and each call runs the same code on the same arguments, so a figure does not depend
on the number of workers (test_plkf checks that it does not).

Workers are spawned, not forked: a fork of a process that holds ONNX Runtime's or BLAS's
threads can deadlock.  Each worker imports the package once (a few seconds).
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Callable, Iterator

from cbc_sim.errors import require_range

_executor: ProcessPoolExecutor | None = None


def available_cores() -> int:
    """The cores this process may run on (its affinity, not the machine's count)."""
    return len(os.sched_getaffinity(0))


@contextmanager
def workers(n: int) -> Iterator[None]:
    """n worker processes for call_all inside the block (n <= 1: every call in this process)."""
    global _executor
    if n <= 1 or _executor is not None:        # nested: the outer block's workers serve
        yield
        return
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as executor:
        _executor = executor
        try:
            yield
        finally:
            _executor = None


def _call(job: tuple) -> object:
    fn, args, kwargs = job
    return fn(*args, **kwargs)


def call_all(fn: Callable, calls: list[tuple[tuple, dict]]) -> list:
    """[fn(*args, **kwargs) for args, kwargs in calls], on the workers when there are any.
    fn must be a module-level function (the workers import it by name); an exception in a
    call is raised here."""
    if _executor is None or len(calls) < 2:
        return [fn(*args, **kwargs) for args, kwargs in calls]
    return list(_executor.map(_call, [(fn, args, kwargs) for args, kwargs in calls]))


def jobs_note(jobs: int) -> str:
    """Where the filters ran, for a results note beside its timing."""
    return "in 1 process" if jobs <= 1 else f"in {jobs} worker processes"


def add_jobs_option(p) -> None:
    """--jobs of a command whose function is wrapped in with_jobs."""
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes the episodes are filtered in (default: the cores available; 1 = none, "
                        "everything in this process); the figures are the same for any number")


def with_jobs(func: Callable) -> Callable:
    """A command function (args.func) that runs inside workers(args.jobs) (add_jobs_option; None
    becomes the cores available)."""
    def run(args) -> int:
        if args.jobs is None:
            args.jobs = available_cores()
        require_range("--jobs", args.jobs, 1)
        with workers(args.jobs):
            return func(args)
    return run
