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
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .errors import StudyError
from .io import atomic_write_text, load, parameters_of, save, summary_of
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
    "t_end_s", "n_steps", "nfev", "wall_time_s", "cell_peclet",
)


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
    """Run one spec and write it atomically (worker side).

    A failing run returns ``{"failed": True, "error": ...}`` instead of raising, so the
    other runs of the study go on; nothing is written for it, and a rerun retries it.
    """
    import warnings

    from .simulation import simulate

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = simulate(spec.parameters, n_cells=spec.n_cells, **spec.options)
        save(ds, path)
    except Exception as e:  # report, never lose the other runs
        return {"failed": True, "slug": spec.slug, "error": f"{type(e).__name__}: {e}"}
    return dict(summary_of(ds), slug=spec.slug)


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
        needed = (set(SUMMARY_COLUMNS) - {"slug"}) | {"outputs_per_decade"}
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
) -> list[dict[str, Any]]:
    """Run specs in parallel into ``folder`` (resumable); summaries in spec order."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob(".*.tmp"):  # leftovers of a killed write
        stale.unlink(missing_ok=True)
    specs = list(specs)
    results: list[dict[str, Any] | None] = [None] * len(specs)
    todo = []
    for k, s in enumerate(specs):
        done = _finished(s, folder / f"{s.slug}.nc")
        if done is None:
            todo.append(k)
        else:
            results[k] = done
    from tqdm import tqdm

    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=desc, unit="run",
               disable=None)
    try:
        if todo and dask:
            _run_dask(specs, todo, folder, dask, results, bar)
        elif todo:
            workers = jobs or os.cpu_count() or 1
            if workers == 1 or len(todo) == 1:
                for k in todo:
                    results[k] = _execute(specs[k], str(folder / f"{specs[k].slug}.nc"))
                    bar.update(1)
            else:
                # Longest runs first keeps both cores busy to the end.
                order = sorted(todo, key=lambda k: -_cost_hint(specs[k]))
                with ProcessPoolExecutor(max_workers=min(workers, len(todo))) as pool:
                    futs = {pool.submit(_execute, specs[k], str(folder / f"{specs[k].slug}.nc")): k
                            for k in order}
                    for fut in as_completed(futs):
                        results[futs[fut]] = fut.result()
                        bar.update(1)
    finally:
        bar.close()
    return [r for r in results if r is not None]


def _cost_hint(spec: RunSpec) -> float:
    from .numbers import time_scales

    ts = time_scales(spec.parameters).nondimensional()
    return spec.n_cells * math.log10(max(ts["relaxation"], 10.0))


def _run_dask(specs: list[RunSpec], todo: list[int], folder: Path, address: str,
              results: list[dict[str, Any] | None], bar: Any) -> None:
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as das_completed
    except ImportError:
        raise ValueError("--dask needs dask.distributed: pip install 'segen[dask]'") from None
    cluster = LocalCluster(processes=True, threads_per_worker=1) if address == "local" else None
    with Client(cluster if cluster is not None else address) as client:
        futs = {client.submit(_execute, specs[k], str(folder / f"{specs[k].slug}.nc"),
                              pure=False): k for k in todo}
        for fut in das_completed(list(futs)):
            results[futs[fut]] = fut.result()
            bar.update(1)
    if cluster is not None:
        cluster.close()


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
              dask: str | None = None, cells: int | None = None) -> dict[str, Any]:
    """Run a study into ``output`` and write its tables, figures and report.

    Returns the dictionary the report is made from (summaries, fits, checks).
    """
    import time

    from .report import write_report

    if cells:
        study = load_study_override(study, cells)
    out = Path(output)
    start = time.perf_counter()
    results = run_many(study.runs, out / "runs", jobs=jobs, dask=dask,
                       desc=f"{study.name} runs")
    check_results = (
        run_many(study.check_runs, out / "runs", jobs=jobs, dask=dask, desc="resolution check")
        if study.check_runs else []
    )
    failed = [r for r in results + check_results if r.get("failed")]
    ok = {r["slug"] for r in results if not r.get("failed")}
    done = Study(study.name, [s for s in study.runs if s.slug in ok], study.check_runs,
                 study.output, study.description, study.kind)
    rows = [r for r in results if not r.get("failed")]
    check_rows = [r for r in check_results if not r.get("failed")]
    write_summary_csv(rows, out / "summary.csv")
    result = write_report(done, rows, check_rows, out) if rows else {}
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
