"""Many runs at once: the summaries of N parameter sets on the same grid, on all cores.

:func:`simulate_many` is the throughput path for fitting closures by repeated solves
and for transient regime maps: each parameter set is integrated as
:func:`segen.cell.simulation.run_summary` integrates it (the same compiled engine, the
same options, the same :class:`~segen.cell.options.RunSummary`), without building a
``xarray.Dataset`` or writing a file, in a pool of worker processes (one per core by
default). A run that fails is reported in its place, with its error; the others go on.

It keeps no file and does not resume: for runs to keep, interrupt and resume, a study
(:func:`segen.study.run_study`) writes each finished run atomically.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

from segen.cell.options import RunOptions
from segen.cell.simulation import run_summary
from segen.core.errors import InputError
from segen.core.processes import pool_context
from segen.integrate.protocol import SolverError
from segen.laws.parameters import Parameters

__all__ = ["simulate_many", "BatchRun"]

#: One result of :func:`simulate_many`: the run's summary dict, or a failure record.
BatchRun = dict[str, Any]


def _one_run(parameters: Parameters, options: RunOptions) -> BatchRun:
    """The summary of one run, with the warnings it raised; a failure as a record.

    The errors a run can end with (a bad value for this parameter set, a failed
    integration) are the run's result; anything else is a bug and propagates.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = run_summary(parameters, options)
        except (InputError, SolverError) as e:
            summary = {"status": "failed", "error": f"{type(e).__name__}: {e}",
                       "mu0": parameters.cell.mu0,
                       "size_ratio": parameters.material.size_ratio}
    summary["warnings"] = [f"{w.category.__name__}: {w.message}" for w in caught]
    return summary


def _chunk(args: tuple[Sequence[Parameters], RunOptions]) -> list[BatchRun]:
    """The runs of one chunk, in order (what a worker process is sent)."""
    parameter_sets, options = args
    return [_one_run(p, options) for p in parameter_sets]


def simulate_many(
    parameter_sets: Sequence[Parameters],
    options: RunOptions | None = None,
    *,
    jobs: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    **overrides: Any,
) -> list[BatchRun]:
    """The summaries of many runs, on ``jobs`` processes.

    Parameters
    ----------
    parameter_sets : sequence of Parameters
        The runs (see :func:`segen.laws.parameters.paper_parameters`).
    options : RunOptions, optional
        Resolution, tolerances and stopping rule, the same for every run (defaults of
        :class:`segen.cell.options.RunOptions`).
    jobs : int, optional
        Worker processes; default the number of cores this process may use. With 1 the
        runs are made in this process, one after the other.
    progress : callable, optional
        Called as ``progress(done, total)`` after each finished chunk of runs.
    **overrides
        Fields of :class:`~segen.cell.options.RunOptions` (``n_cells=100, rtol=1e-6``).

    Returns
    -------
    list of dict
        In the order of ``parameter_sets``: each run's
        :meth:`~segen.cell.options.RunSummary.to_dict` (what ``segen run --json``
        prints), with ``"warnings"``, the texts of the warnings the run raised; a run
        that failed (:class:`~segen.core.errors.InputError` or
        :class:`~segen.integrate.protocol.SolverError`) is ``{"status": "failed",
        "error": ..., "mu0": ..., "size_ratio": ..., "warnings": [...]}``.

    Raises
    ------
    segen.core.errors.InputError
        For an unknown option, a value out of range, ``jobs < 1`` or an entry that is
        not a :class:`~segen.laws.parameters.Parameters`, before any run starts.

    Notes
    -----
    On Linux, from a process with one thread, the workers are forked
    (:func:`segen.core.processes.fork_is_safe`): the first run is made in this process,
    which loads the compiled kernels, and the forked workers inherit them, so a call
    starts in milliseconds. Elsewhere they are spawned (a fresh interpreter each, which
    loads the kernels from numba's cache: about a second of start-up per worker, paid
    once per call; a script then needs the ``if __name__ == "__main__":`` guard). The
    runs are sent in chunks (about four per worker),
    so the cost of sending a run and its result is small against the run itself. The
    numbers are those of :func:`segen.cell.simulation.run_summary` for the same
    arguments, to the last bit: the processes run the same compiled code on the same
    inputs (only ``wall_time_s`` differs).
    """
    opts = RunOptions.from_mapping(overrides, base=options).resolved()
    runs = list(parameter_sets)
    for k, p in enumerate(runs):
        if not isinstance(p, Parameters):
            raise InputError(f"parameter_sets[{k}] is a {type(p).__name__}, not a Parameters "
                             "(segen.paper_parameters(mu0, R) makes one)")
    if jobs is None:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InputError(f"jobs = {jobs!r} must be a whole number of processes >= 1")
    total = len(runs)
    if jobs == 1 or total < 2:
        out: list[BatchRun] = []
        for p in runs:
            out.append(_one_run(p, opts))
            if progress is not None:
                progress(len(out), total)
        return out
    from concurrent.futures import ProcessPoolExecutor

    jobs = min(jobs, total)
    ctx = pool_context(jobs)
    results: list[BatchRun] = []
    if ctx.get_start_method() == "fork":
        # The first run here: it loads the compiled kernels into this process, which
        # the forked workers then inherit instead of each loading them again.
        results.append(_one_run(runs[0], opts))
        if progress is not None:
            progress(1, total)
    rest = runs[len(results):]
    size = max(1, -(-len(rest) // (4 * jobs)))  # ceil: about four chunks per worker
    chunks = [(rest[i:i + size], opts) for i in range(0, len(rest), size)]
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        for part in pool.map(_chunk, chunks):
            results.extend(part)
            if progress is not None:
                progress(len(results), total)
    return results

