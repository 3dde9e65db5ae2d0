"""The batch path: segen.simulate_many against run_summary, run by run."""

from __future__ import annotations

import multiprocessing
import warnings

import pytest

import segen
from segen.cell.simulation import run_summary
from segen.core.errors import InputError
from segen.laws.parameters import paper_parameters
from segen.study import batch

OPTIONS = dict(n_cells=20, rtol=1e-5, t_max=50.0)


def _serial(prms):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [run_summary(p, **OPTIONS) for p in prms]


def _numbers(summary):
    return {k: v for k, v in summary.items() if k not in ("wall_time_s", "warnings")}


@pytest.mark.parametrize("jobs, start", [(1, None), (2, "fork"), (2, "spawn")])
def test_summaries_equal_run_summary_to_the_last_bit(jobs, start, monkeypatch):
    if start is not None:  # both ways of starting the workers, whichever this process allows
        monkeypatch.setattr(batch, "pool_context",
                            lambda jobs: multiprocessing.get_context(start))
    prms = [paper_parameters(0.8, 2.5), paper_parameters(0.5, 1.25), paper_parameters(1.2, 2.0)]
    out = segen.simulate_many(prms, jobs=jobs, **OPTIONS)
    assert [_numbers(s) for s in out] == [_numbers(s) for s in _serial(prms)]
    assert all(isinstance(s["warnings"], list) for s in out)


def test_a_failed_run_is_reported_in_its_place_and_the_others_go_on():
    good = paper_parameters(0.8, 2.5)
    # a depth that overflows: refused by the run (InputError), not by simulate_many
    bad = paper_parameters(1e308, 2.5)
    out = segen.simulate_many([good, bad, good], jobs=2, **OPTIONS)
    assert out[1]["status"] == "failed" and "mu0" in out[1]["error"]
    assert out[1]["mu0"] == 1e308
    assert _numbers(out[0]) == _numbers(out[2]) == _numbers(_serial([good])[0])


def test_progress_counts_to_the_total():
    seen = []
    segen.simulate_many([paper_parameters(0.8, 2.5)] * 3, jobs=1,
                        progress=lambda d, n: seen.append((d, n)), **OPTIONS)
    assert seen == [(1, 3), (2, 3), (3, 3)]


@pytest.mark.parametrize("kwargs, match", [
    (dict(jobs=0), "jobs = 0"),
    (dict(jobs=1.5), "jobs = 1.5"),
    (dict(jobs=True), "jobs = True"),
    (dict(n_cells=-3), "n_cells"),
    (dict(no_such_option=1), "no_such_option"),
])
def test_bad_arguments_are_refused_before_any_run(kwargs, match):
    with pytest.raises(InputError, match=match):
        segen.simulate_many([paper_parameters(0.8, 2.5)], **kwargs)


def test_an_entry_that_is_not_parameters_is_refused():
    with pytest.raises(InputError, match=r"parameter_sets\[1\] is a dict"):
        segen.simulate_many([paper_parameters(0.8, 2.5), {"mu0": 0.8}])


def test_no_runs_give_no_results():
    assert segen.simulate_many([]) == []
