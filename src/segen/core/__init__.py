"""segen.core: what every other part of segen stands on, and no physics.

Holds the error kinds (:mod:`~segen.core.errors`), the one compiler decorator and its
cache (:mod:`~segen.core.jit`), record fields with units and ranges and their checks
(:mod:`~segen.core.records`), reading TOML (:mod:`~segen.core.tomlfile`), netCDF
files and atomic writes (:mod:`~segen.core.io`), stop signals and child processes
(:mod:`~segen.core.signals`), when worker pools may fork
(:mod:`~segen.core.processes`) and the small Markdown-to-HTML converter of the reports
(:mod:`~segen.core.markdown`).

May import: nothing of segen outside this folder.
"""
