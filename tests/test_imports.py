"""The package's shape: imports flow one way, and ``import segen`` stays cheap."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import segen

SRC = Path(segen.__file__).parent


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """segen module -> the segen modules it imports, at module level or inside functions.

    Deferred imports count too: a cycle through them is still a cycle of dependence,
    only hidden from the interpreter.
    """
    modules = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                # "from . import x" names a submodule x, or an attribute of the package
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in node.names]
            for t in targets:
                while t and t not in modules:  # segen.x.y -> segen.x if y is an attribute
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"b2"}, "b2": {"b"}}) == ["b", "b2", "b"]


def test_the_graph_sees_relative_and_deferred_imports():
    g = import_graph()
    assert "segen.parameters" in g["segen.io"]  # module level, relative
    assert "segen.study" in g["segen.report"]
    assert "segen.report" in g["segen.cli"]  # deferred, inside a function
    assert "segen" in g["segen.cli"]  # from . import __version__


def test_no_import_cycle_among_segen_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _python(code: str) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_import_segen_is_cheap_and_exports_the_public_names():
    heavy = _python("import sys, segen; print(sorted(m for m in ('numpy', 'scipy', 'xarray', "
                    "'matplotlib', 'numba', 'h5netcdf') if m in sys.modules))")
    assert heavy == "[]"
    out = _python("import segen, segen.io, segen.simulation, segen.steady, segen.parameters\n"
                  "print(segen.simulate is segen.simulation.simulate,"
                  " segen.steady_state is segen.steady.steady_state,"
                  " segen.paper_parameters is segen.parameters.paper_parameters,"
                  " segen.save is segen.io.save, segen.open is segen.io.load)")
    assert out == "True True True True True"


def test_unknown_names_raise_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        segen.simulat  # noqa: B018
    assert {"simulate", "open", "save", "paper_parameters", "steady_state"} <= set(dir(segen))


def test_a_public_name_whose_module_is_missing_does_not_break_import(monkeypatch):
    # e.g. segen.budget where its module is not installed: AttributeError, so that
    # hasattr() and getattr(segen, name, None) work, and `import segen` never fails
    monkeypatch.setitem(segen._EXPORTS, "extra", ("segen.no_such_module", "extra"))
    with pytest.raises(AttributeError, match="segen.extra is not available"):
        segen.extra  # noqa: B018
    assert not hasattr(segen, "extra")
