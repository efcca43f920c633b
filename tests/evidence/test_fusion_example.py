"""The example script runs with tiny arguments and writes a PNG."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_fuse_three_sources_example_writes_png(tmp_path, monkeypatch, capsys):
    out = tmp_path / "fusion.png"
    monkeypatch.setattr(sys, "argv", ["fuse_three_sources.py", "--frames", "40", "--out", str(out)])
    runpy.run_path(str(ROOT / "examples" / "fuse_three_sources.py"), run_name="__main__")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "Trace(batch_shape=(40,)" in printed and f"wrote {out}" in printed
