"""segen.study: sets of runs described by a TOML file, run resumably, and reported.

Holds the study itself (:mod:`~segen.study.studies`: loading, running, the result),
the executor that survives kills, crashes and full disks
(:mod:`~segen.study.executor`), many runs' summaries at once on every core
(:mod:`~segen.study.batch`), power-law fits with intervals
(:mod:`~segen.study.fits`), the figures (:mod:`~segen.study.plotting`) and the report
(:mod:`~segen.study.report`).

May import: :mod:`segen.core`, :mod:`segen.laws`, :mod:`segen.integrate`,
:mod:`segen.energy`, :mod:`segen.cell`.
"""

from segen.study.studies import (
    StudyResult,
    load_study,
    paper_study_path,
    run_study,
)

__all__ = ["StudyResult", "load_study", "paper_study_path", "run_study"]
