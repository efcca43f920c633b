"""The public face of evidence: plugins use public names only, and type checkers can see them.

``predictors``, ``context`` and ``earlyturn`` are written exactly as a
third-party plugin would be, so none of their modules (docstring examples
included) may import a private module or a private name of ``evidence``.
Tests may: they check the internals.
"""

from __future__ import annotations

import ast
import doctest
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

import evidence
import evidence.sources

ROOT = Path(__file__).resolve().parents[1]
PLUGIN_PACKAGES = ("predictors", "context", "earlyturn")


def _private(dotted: str) -> bool:
    parts = dotted.split(".")
    return parts[0] == "evidence" and any(p.startswith("_") and not p.startswith("__") for p in parts[1:])


def private_evidence_imports(tree: ast.AST) -> Iterator[tuple[int, str]]:
    """``(line, what)`` for every import of a private module or name of evidence in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from ((node.lineno, a.name) for a in node.names if _private(a.name))
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] != "evidence":
                continue
            if _private(node.module):
                yield node.lineno, f"from {node.module} import ..."
                continue
            for a in node.names:
                if _private(f"{node.module}.{a.name}"):
                    yield node.lineno, f"from {node.module} import {a.name}"
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            arg = node.args[0].value
            if name in ("import_module", "__import__") and isinstance(arg, str) and _private(arg):
                yield node.lineno, f"{name}({arg!r})"


def _doctest_trees(tree: ast.AST) -> Iterator[tuple[int, ast.AST]]:
    """The examples of every docstring in ``tree``, parsed, with the docstring's line."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if not doc or ">>>" not in doc:
                continue
            line = getattr(node, "lineno", 1)
            for example in doctest.DocTestParser().get_examples(doc):
                try:
                    yield line, ast.parse(example.source)
                except SyntaxError:  # pragma: no cover - a continuation fragment
                    continue


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PLUGIN_PACKAGES)
def test_plugin_packages_import_no_private_evidence_module(package):
    found = []
    for path in _modules(package):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        found += [f"{path.relative_to(ROOT)}:{line}: {what}" for line, what in private_evidence_imports(tree)]
        for line, example in _doctest_trees(tree):
            found += [f"{path.relative_to(ROOT)}:{line} (docstring example): {what}"
                      for _, what in private_evidence_imports(example)]
    assert not found, ("modules outside evidence must use its public names (evidence, evidence.sources, "
                       "evidence.kernels, ...):\n" + "\n".join(found))


def test_the_private_import_check_catches_every_form():
    code = ("import evidence._jit\nfrom evidence._mass import Mass\nfrom evidence import _fmt\n"
            "from evidence.sources import _check_frame\nfrom evidence.testing._conformance import Check\n"
            "importlib.import_module('evidence._frame')\n"
            "import evidence\nfrom evidence import Frame, Mass\nfrom evidence.sources import as_mask\n"
            "from evidence.kernels import compile_kernel\nfrom evidence import __version__\n")
    assert [line for line, _ in private_evidence_imports(ast.parse(code))] == [1, 2, 3, 4, 5, 6]
    doc = 'def f():\n    """\n    >>> from evidence._mass import Mass\n    """\n'
    assert [list(private_evidence_imports(t)) for _, t in _doctest_trees(ast.parse(doc))] == [
        [(1, "from evidence._mass import ...")]]


def test_the_plugin_helpers_are_public_and_documented():
    for name in ("as_mask", "mask_values", "vacate", "ATTRIBUTES", "ABILITIES", "interface_problems"):
        assert name in evidence.sources.__all__, name
        assert getattr(evidence.sources, name).__doc__ or name.isupper(), name
    from evidence.kernels import __all__ as kernels
    assert kernels == ["compile_kernel"]
    doc = (ROOT / "docs" / "evidence.md").read_text(encoding="utf-8")
    for name in ("as_mask", "mask_values", "vacate", "compile_kernel", "source_checks", "CHECKS"):
        assert re.search(rf"`[\w.]*\b{name}\b", doc), name


def test_type_checkers_see_every_lazy_name():
    """``evidence/__init__.py`` imports each exported name under TYPE_CHECKING from the module that defines it."""
    tree = ast.parse((ROOT / "evidence" / "__init__.py").read_text(encoding="utf-8"))
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING")
    seen = {a.name: node.module for node in block.body if isinstance(node, ast.ImportFrom) for a in node.names
            if a.asname == a.name}
    assert seen == evidence._EXPORTS
    for name, module in evidence._EXPORTS.items():
        value = getattr(evidence, name)
        if isinstance(value, type) or callable(value):
            assert value.__module__ == module, name


@pytest.mark.parametrize("package", ["evidence", "predictors", "context", "earlyturn"])
def test_packages_ship_a_py_typed_marker(package):
    assert (ROOT / package / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert "py.typed" in data["tool"]["setuptools"]["package-data"][package]


def test_public_names_of_the_plugin_contract_are_the_ones_the_docs_use():
    page = (ROOT / "docs" / "sources.md").read_text(encoding="utf-8")
    assert not re.findall(r"from evidence\._\w+ import|from evidence import _", page)


def _api_table() -> dict[str, str]:
    """The rows of the table of every exported name in docs/evidence.md: name -> its description."""
    page = (ROOT / "docs" / "evidence.md").read_text(encoding="utf-8")
    section = page[page.index("## The public API"):]
    section = section[:section.index("\n## ", 1)]
    rows = re.findall(r"^\| `(\w+)` \| (.*) \|$", section, flags=re.MULTILINE)
    names = [name for name, _ in rows]
    assert len(names) == len(set(names)), f"docs/evidence.md lists a name twice: {names}"
    return dict(rows)


def test_every_exported_name_of_evidence_is_documented_on_one_page():
    table = _api_table()
    exported = set(evidence.__all__)
    assert not exported - table.keys(), (
        f"docs/evidence.md, section 'The public API': no row for {sorted(exported - table.keys())}")
    assert not table.keys() - exported, (
        f"docs/evidence.md, section 'The public API': rows for names evidence does not export: "
        f"{sorted(table.keys() - exported)}")
    import importlib

    for name in evidence.__all__:
        value = getattr(evidence, name)
        if not hasattr(value, "__path__") and type(value).__name__ != "module":
            continue
        module = importlib.import_module(f"evidence.{name}")
        missing = [n for n in module.__all__ if not re.search(rf"`{n}`", table[name])]
        assert not missing, f"docs/evidence.md: the row of evidence.{name} does not name {missing}"
