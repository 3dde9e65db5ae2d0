"""Studies: sets of runs described by a TOML file, run in parallel, resumably.

A study file::

    [study]
    name = "paper"
    cells = 400            # resolution of every run
    check_cells = 800      # optional: every run again at this resolution
    output = "results"     # default output folder

    [study.run]            # options of segen.simulation.simulate
    rtol = 1e-8

    [base.cell]            # parameter changes applied to every run
    phi_mean = 0.5

    [[grid]]               # Cartesian products of parameter values (union of grids)
    mu0 = [0.5, 0.8]
    size_ratio = [1.25, 2.5]

Each run is written atomically to ``OUT/runs/<slug>.nc``; a rerun loads the files
whose stored parameters and resolution match and recomputes nothing else, so a
study killed at any point loses no finished run. Runs go to a process pool over
the machine's cores, or to a Dask cluster (``dask="local"`` or a scheduler
address; needs ``pip install segen[dask]``).
"""

from __future__ import annotations

import csv
import itertools
import logging
import math
import os
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .errors import InputError
from .io import atomic_write_text, load, parameters_of, summary_of
from .parameters import Parameters
from .simulation import resolved_options

__all__ = [
    "Study",
    "StudyError",
    "RunSpec",
    "load_study",
    "paper_study_path",
    "run_study",
    "PowerLawFit",
    "fit_power_law",
    "SUMMARY_COLUMNS",
]

log = logging.getLogger(__name__)

#: Columns of ``summary.csv`` (one row per run).
SUMMARY_COLUMNS = (
    "slug", "mu0", "size_ratio", "n_cells", "h", "Pe", "Sc", "Sc_tangent", "Pe_sr", "Pe_sr_tangent",
    "Fr", "Ri", "E_gp", "E_k", "E_k_species", "E_gp_fraction", "M", "phase_time",
    "ke_equilibrium_time", "gpe_equilibrium_time", "budget_residual_gp", "budget_residual_k",
    "mass_error", "wall_stress", "inertial_min", "inertial_max", "steady", "status", "t_end",
    "t_end_s", "n_steps", "nfev", "wall_time_s", "cell_peclet", "error",
)


class StudyError(RuntimeError):
    """Some runs of a study failed; the others were written and reported."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: its parameters, resolution and file name."""

    parameters: Parameters
    n_cells: int
    slug: str
    options: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)


@dataclass
class Study:
    """A parsed study file."""

    name: str
    runs: list[RunSpec]
    check_runs: list[RunSpec]
    output: str | None = None
    description: str = ""
    kind: str = "generic"


def paper_study_path() -> Path:
    """The study file of the paper's 18 runs, shipped with the package."""
    return Path(str(resources.files("segen") / "studies" / "paper.toml"))


def _slug(values: dict[str, Any], n_cells: int) -> str:
    parts = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items()]
    return "_".join(parts + [f"N={n_cells}"]).replace("/", "-")


def load_study(path: str | os.PathLike[str], cells: int | None = None) -> Study:
    """Parse a study TOML file (see the module docstring).

    Raises
    ------
    ValueError
        With a message naming the offending table or key.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"study file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"study file {str(path)!r} is not valid TOML: {e}") from None
    unknown = set(doc) - {"study", "base", "grid"}
    if unknown:
        raise ValueError(f"study file: unknown table(s) {', '.join(sorted(unknown))}")
    from .simulation import check_run_options

    for table in ("study", "base"):
        if not isinstance(doc.get(table, {}), dict):
            raise ValueError(f"study file: [{table}] must be a table")
    meta = dict(doc.get("study", {}))
    options = dict(meta.pop("run", {}))
    if not isinstance(options, dict):
        raise ValueError("study file: [study.run] must be a table")
    if "n_cells" in options:
        raise ValueError("study file: set the resolution with [study] cells, not [study.run]")
    check_run_options(options)
    n_cells = cells or meta.pop("cells", 200)
    if isinstance(n_cells, bool) or not isinstance(n_cells, int):
        raise ValueError(f"study file: cells = {n_cells!r} must be an integer")
    meta.pop("cells", None)
    check = meta.pop("check_cells", None)
    name = str(meta.pop("name", path.stem))
    output = meta.pop("output", None)
    description = str(meta.pop("description", ""))
    kind = str(meta.pop("kind", "generic"))
    if meta:
        raise ValueError(f"study file: unknown [study] key(s) {', '.join(sorted(meta))}")
    base_doc = doc.get("base", {})
    for g, v in base_doc.items():
        if not isinstance(v, dict):
            raise ValueError(f"study file: [base.{g}] must be a table")
    base = Parameters.from_dict({g: dict(v) for g, v in base_doc.items()})
    grids = doc.get("grid", [])
    if not grids or not isinstance(grids, list):
        raise ValueError("study file: no [[grid]] of runs")
    combos: list[dict[str, Any]] = []
    for g in grids:
        keys = list(g)
        vals = [v if isinstance(v, list) else [v] for v in g.values()]
        for combo in itertools.product(*vals):
            d = dict(zip(keys, combo, strict=True))
            if d not in combos:
                combos.append(d)

    def specs(n: int) -> list[RunSpec]:
        return [RunSpec(base.with_(**c), n, _slug(c, n), options) for c in combos]

    runs = specs(n_cells)
    check_runs = specs(int(check)) if check else []
    return Study(name, runs, check_runs, output, description, kind)


def _execute(spec: RunSpec, path: str) -> dict[str, Any]:
    """Run one spec and write it atomically (worker side): :func:`segen.executor.execute`.

    A failing run, or one that violates :data:`segen.executor.LIMITS`, returns
    ``{"failed": True, "error": ...}`` instead of raising, so the other runs of the
    study go on; nothing is written for it, and a rerun retries it.
    """
    from .executor import execute

    return execute(spec, path)


def _finished(spec: RunSpec, path: Path) -> dict[str, Any] | None:
    """The summary of a finished run file that matches ``spec``, else None."""
    if not path.exists():
        return None
    try:
        ds = load(path)
        if parameters_of(ds) != spec.parameters or ds.sizes["z"] != spec.n_cells:
            log.warning("%s holds another run: recomputing", path)
            return None
        summary = summary_of(ds)
        needed = (set(SUMMARY_COLUMNS) - {"slug", "error"}) | {"outputs_per_decade"}
        if not needed <= set(summary):
            log.warning("%s was written by an older segen: recomputing", path)
            return None
        wanted = resolved_options(spec.options)
        for key in ("method", "rtol", "atol", "steady_tol", "t_max", "initial",
                    "outputs_per_decade", "max_wall_time", "stress_regularisation"):
            if summary.get(key) != wanted[key]:
                log.warning("%s was made with %s = %r, not %r: recomputing", path, key,
                            summary.get(key), wanted[key])
                return None
        if summary.get("status") == "wall_time":
            return None  # cut short by a wall-clock limit: try again
        from .executor import invariant_violations

        bad = invariant_violations(summary)
        if bad:  # written before the limits existed: never report it as a result
            log.warning("%s violates %s: recomputing", path, "; ".join(bad))
            return None
        return dict(summary, slug=spec.slug)
    except Exception as e:  # a damaged file is recomputed, never trusted
        log.warning("cannot read %s (%s): recomputing", path, e)
        return None


def run_many(
    specs: Iterable[RunSpec],
    folder: str | os.PathLike[str],
    *,
    jobs: int | None = None,
    dask: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    desc: str = "runs",
    max_wall_time: float | None = None,
) -> list[dict[str, Any]]:
    """Run specs in parallel into ``folder`` (resumable); summaries in spec order.

    Parameters
    ----------
    specs : iterable of RunSpec
        The runs; those with a matching finished file in ``folder`` are not rerun.
    folder : path
        Output directory of the run files (locked for this study while it runs).
    jobs : int, optional
        Worker processes (default: the number of cores); 1 runs in this process.
    dask : str, optional
        A Dask scheduler address, or ``"local"``.
    desc : str
        Label of the progress bar.
    max_wall_time : float, optional
        Wall-clock limit of the whole call [s]: at it the study stops like SIGTERM.

    Returns
    -------
    list of dict
        One summary per spec (``{"failed": True, "error": ...}`` for a failed run).

    Raises
    ------
    segen.executor.StudyStopped
        On SIGINT/SIGTERM/SIGHUP, at ``max_wall_time`` or after a write that cannot
        succeed; finished runs are kept and no temporary file is left.
    segen.executor.StudyLocked
        If another live study writes ``folder``.
    segen.errors.InputError
        If ``folder`` cannot be written.
    """
    import time

    from .executor import remove_temporaries, run_dask, run_local, study_session

    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise InputError(f"jobs = {jobs!r} must be a positive integer (worker processes)")
    deadline = None if max_wall_time is None else time.monotonic() + max_wall_time
    folder = Path(folder)
    with study_session(folder) as sess:
        remove_temporaries(folder)  # leftovers of a killed write
        specs = list(specs)
        results: list[dict[str, Any] | None] = [None] * len(specs)
        todo = []
        for k, s in enumerate(specs):
            done = _finished(s, folder / f"{s.slug}.nc")
            if done is None:
                todo.append(k)
            else:
                results[k] = done
        sess.total += len(specs)
        sess.finished += len(specs) - len(todo)
        from tqdm import tqdm

        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=desc, unit="run",
                   disable=None)
        try:
            if todo and dask:
                run_dask(specs, todo, folder, dask, results, bar, sess, deadline)
            elif todo:
                # Longest runs first keeps both cores busy to the end.
                order = sorted(todo, key=lambda k: -_cost_hint(specs[k]))
                run_local(specs, order, folder, jobs or os.cpu_count() or 1, results, bar,
                          sess, deadline)
        finally:
            bar.close()
            remove_temporaries(folder)
    return [r for r in results if r is not None]


def _cost_hint(spec: RunSpec) -> float:
    from .numbers import time_scales

    ts = time_scales(spec.parameters).nondimensional()
    return spec.n_cells * math.log10(max(ts["relaxation"], 10.0))


def write_summary_csv(rows: list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """``summary.csv``: one row per run, columns :data:`SUMMARY_COLUMNS`."""
    import io as _io

    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SUMMARY_COLUMNS})
    return atomic_write_text(path, buf.getvalue())


@dataclass(frozen=True)
class PowerLawFit:
    """``y = prefactor * x^exponent`` fitted by least squares in log space.

    ``*_ci`` are 95 % confidence intervals (Student t with n - 2 degrees of freedom).
    """

    exponent: float
    exponent_ci: tuple[float, float]
    prefactor: float
    prefactor_ci: tuple[float, float]
    r_squared: float
    n: int
    x_name: str = "x"
    y_name: str = "y"

    def __call__(self, x: Any) -> Any:
        return self.prefactor * np.asarray(x, dtype=float) ** self.exponent

    def as_dict(self) -> dict[str, Any]:
        return {
            "x": self.x_name, "y": self.y_name, "exponent": self.exponent,
            "exponent_ci_low": self.exponent_ci[0], "exponent_ci_high": self.exponent_ci[1],
            "prefactor": self.prefactor, "prefactor_ci_low": self.prefactor_ci[0],
            "prefactor_ci_high": self.prefactor_ci[1], "r_squared": self.r_squared, "n": self.n,
        }


def fit_power_law(x: Any, y: Any, x_name: str = "x", y_name: str = "y") -> PowerLawFit:
    """Fit ``log10 y = log10 c + b log10 x`` by ordinary least squares.

    Parameters
    ----------
    x, y : array_like
        Positive data (at least 3 points).
    x_name, y_name : str
        Labels kept in the result.

    Returns
    -------
    PowerLawFit
        Exponent b and prefactor c with 95 % confidence intervals.
    """
    lx, ly = np.log10(np.asarray(x, float)), np.log10(np.asarray(y, float))
    ok = np.isfinite(lx) & np.isfinite(ly)
    lx, ly = lx[ok], ly[ok]
    n = lx.size
    if n < 3:
        raise ValueError(f"a power-law fit needs at least 3 positive points, got {n}")
    res = stats.linregress(lx, ly)
    t = float(stats.t.ppf(0.975, n - 2))
    b, a = float(res.slope), float(res.intercept)
    sb, sa = float(res.stderr), float(res.intercept_stderr)
    return PowerLawFit(
        exponent=b, exponent_ci=(b - t * sb, b + t * sb),
        prefactor=10**a, prefactor_ci=(10 ** (a - t * sa), 10 ** (a + t * sa)),
        r_squared=float(res.rvalue**2), n=n, x_name=x_name, y_name=y_name,
    )


def run_study(study: Study, output: str | os.PathLike[str], *, jobs: int | None = None,
              dask: str | None = None, cells: int | None = None,
              max_wall_time: float | None = None) -> dict[str, Any]:
    """Run a study into ``output`` and write its tables, figures and report.

    ``max_wall_time`` [s] limits the whole study: at it the study stops like SIGTERM
    (:class:`segen.executor.StudyStopped`; a rerun resumes). Returns the dictionary
    the report is made from (summaries, fits, checks).
    """
    import time

    from .executor import study_session
    from .report import write_report

    if cells:
        study = load_study_override(study, cells)
    out = Path(output)
    start = time.perf_counter()
    with study_session(out / "runs"):  # one study per directory (docs/faults.md)
        results = run_many(study.runs, out / "runs", jobs=jobs, dask=dask,
                           desc=f"{study.name} runs", max_wall_time=max_wall_time)
        left = None if max_wall_time is None else max_wall_time - (time.perf_counter() - start)
        check_results = (
            run_many(study.check_runs, out / "runs", jobs=jobs, dask=dask,
                     desc="resolution check", max_wall_time=left)
            if study.check_runs else []
        )
    failed = [r for r in results + check_results if r.get("failed")]
    ok = {r["slug"] for r in results if not r.get("failed")}
    done = Study(study.name, [s for s in study.runs if s.slug in ok], study.check_runs,
                 study.output, study.description, study.kind)
    rows = [r for r in results if not r.get("failed")]
    check_rows = [r for r in check_results if not r.get("failed")]
    write_summary_csv(rows + [r for r in results if r.get("failed")], out / "summary.csv")
    result = write_report(done, rows, check_rows, out, failed) if rows else {}
    elapsed = time.perf_counter() - start
    log.info("study %s: %d runs (+%d checks) in %.1f s", study.name, len(rows),
             len(check_rows), elapsed)
    if failed:
        detail = "; ".join(f"{r['slug']}: {r['error']}" for r in failed[:3])
        raise StudyError(f"{len(failed)} run(s) failed and were not written (a rerun retries "
                         f"them); {len(rows)} written and reported in {out}: {detail}")
    return dict(result, elapsed_s=elapsed, report=out / "report.md")


def load_study_override(study: Study, cells: int) -> Study:
    """The same study at another resolution (the check doubles it)."""
    runs = [RunSpec(r.parameters, cells, r.slug.rsplit("_N=", 1)[0] + f"_N={cells}", r.options)
            for r in study.runs]
    checks = [RunSpec(r.parameters, 2 * cells, r.slug.rsplit("_N=", 1)[0] + f"_N={2 * cells}",
                      r.options) for r in study.runs] if study.check_runs else []
    return Study(study.name, runs, checks, study.output, study.description, study.kind)
