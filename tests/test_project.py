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


def test_import_predictors_does_not_import_torch():
    assert "torch" not in _imported_after("import predictors")
