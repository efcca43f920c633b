"""The project's own promises: the Quickstart, CI and the import rules."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quickstart_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    return [block.strip() for block in re.findall(r"```bash\n(.*?)```", section, flags=re.S)]


def test_quickstart_has_exactly_two_commands():
    commands = _quickstart_commands()
    assert len(commands) == 2, commands
    assert all("\n" not in c for c in commands), "each Quickstart command must be one line"
    assert commands[0].endswith("earlyturn run")
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert _quickstart_commands()[1] in ci.splitlines()


def test_torch_range_admits_213_and_excludes_214():
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert '"torch>=2.4,<2.14"' in text


def _imported_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return set(out.stdout.split())


def test_import_evidence_does_not_import_torch_or_plugins():
    mods = _imported_after("import evidence; evidence.Mass; evidence.combine; evidence.available_sources()")
    assert "torch" not in mods
    assert "predictors" not in mods and "earlyturn" not in mods
    assert "numba" not in mods  # the compiled kernels load on the first large binary-frame batch
    assert "matplotlib" not in mods


def test_evidence_imports_only_its_allowed_packages():
    """DESIGN.md: evidence uses numpy, scipy, networkx; two optional imports, each in one place, lazily.

    numba for the compiled kernels (evidence._jit), matplotlib for Fusion.draw
    (networkx draws with it).
    """
    import ast
    allowed = {"numpy", "scipy", "networkx", "evidence", "hypothesis"}  # hypothesis: evidence.testing
    optional = {"numba": ("_jit.py", "_sparse_jit.py"), "matplotlib": ("fusion.py",)}
    for path in sorted(ROOT.joinpath("evidence").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top in allowed:
                    continue
                assert path.name in optional.get(top, ()), f"{path.relative_to(ROOT)} imports {name}"


def test_import_predictors_does_not_import_torch():
    assert "torch" not in _imported_after("import predictors")


PACKAGES = ("evidence", "predictors", "context", "earlyturn")


def test_architecture_page_names_every_module_where_it_is():
    """docs/architecture.md names each module of the four packages by its path, and no path that is gone."""
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`((?:%s)/[\w/]*\.py)`" % "|".join(PACKAGES), page))
    modules = {p.relative_to(ROOT).as_posix() for package in PACKAGES
               for p in (ROOT / package).rglob("*.py") if "__pycache__" not in p.parts}
    assert not modules - named, f"docs/architecture.md does not name {sorted(modules - named)}"
    assert not named - modules, f"docs/architecture.md names modules that do not exist: {sorted(named - modules)}"


def _import_graph(deferred: bool) -> dict[str, set[str]]:
    """Module -> the modules of the four packages it imports (module level; with ``deferred``, in functions too).

    Imports under ``if TYPE_CHECKING:`` never run and are left out; relative imports are resolved.
    """
    import ast

    paths = {}
    for package in PACKAGES:
        for p in (ROOT / package).rglob("*.py"):
            if "__pycache__" in p.parts:
                continue
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            paths[".".join(parts)] = (p, is_package)

    def resolve(name: str) -> str | None:
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    def imports(node: ast.AST, module: str, is_package: bool) -> list[str]:
        found = []
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                found += [n for c in child.orelse for n in imports(ast.Module([c], []), module, is_package)]
                continue
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and not deferred:
                continue
            if isinstance(child, ast.Import):
                found += [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    here = module.split(".") if is_package else module.split(".")[:-1]
                    here = here[:len(here) - child.level + 1]
                    base = ".".join(here + ([base] if base else []))
                found += [base] + [f"{base}.{a.name}" for a in child.names]
            else:
                found += imports(child, module, is_package)
        return found

    graph: dict[str, set[str]] = {}
    for module, (path, is_package) in paths.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        targets = {resolve(name) for name in imports(tree, module, is_package)}
        graph[module] = {t for t in targets if t and t != module}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module, each sorted."""
    import networkx as nx

    g = nx.DiGraph([(a, b) for a, targets in graph.items() for b in targets])
    return sorted(sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1)


def test_no_import_circle_at_import_time():
    """What runs when a module is imported (module-level imports, not TYPE_CHECKING ones) is a DAG."""
    assert _circles(_import_graph(deferred=False)) == []


# Circles that close only through an import inside a function (deferred until the call); each is
# known and has its reason. A new one fails: cut it, as earlyturn/data/cache.py cut
# dataset -> simulator/segment -> dataset, or add it here with the reason it has to stay.
KNOWN_DEFERRED_CIRCLES: list[list[str]] = [
    # none: evidence._sparse registers Mass.to_sparse's conversion and names the dense rules from
    # evidence._fmt (a leaf), and earlyturn.shared holds what models and stack both need
]


def test_deferred_import_circles_are_the_known_ones():
    circles = _circles(_import_graph(deferred=True))
    assert circles == sorted(KNOWN_DEFERRED_CIRCLES), (
        f"import circles through function-level imports: {circles}; known: {KNOWN_DEFERRED_CIRCLES}")


def test_the_import_graph_sees_every_form():
    graph = _import_graph(deferred=True)
    assert "evidence._frame" in graph["evidence._mass"]                    # from evidence._frame import
    assert "earlyturn.data._errors" in graph["earlyturn.data.dataset"]     # from ._errors import (relative)
    assert "evidence.fusion" not in graph["evidence._trace"]               # under TYPE_CHECKING only
    assert "earlyturn.stack" in graph["earlyturn.models"]                  # inside a function
    assert "earlyturn.models" not in graph["earlyturn.stack"]              # cut: earlyturn.shared
    assert "earlyturn.stack" not in _import_graph(deferred=False)["earlyturn.models"]
