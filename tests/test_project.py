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
