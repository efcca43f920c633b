"""The files a fitted model of :mod:`predictors` is saved as: a JSON config beside an ``.npz`` of arrays.

Nothing in either file is executed on load (JSON, and ``numpy.load(allow_pickle=False)``). The
models that write such a pair (``prefix_stats``, ``window_baseline``; ``lstm`` for its config)
find, write and read it with these helpers, so a file that is missing, unreadable, of another format or
version, or whose arrays file points elsewhere fails the same way everywhere: ``error(path,
message)``, an error class of :mod:`predictors.exceptions` that names the file.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from evidence.files import atomic_write

__all__ = ["file_pair", "write_pair", "read_config", "read_arrays"]


def file_pair(path: str | os.PathLike[str], stem: str) -> tuple[Path, Path]:
    """``(config, arrays)``: ``path`` with ``.json`` and ``.npz`` if it ends in either, else ``path/stem.*``."""
    path = Path(path)
    if path.suffix in (".json", ".npz"):
        return path.with_suffix(".json"), path.with_suffix(".npz")
    return path / f"{stem}.json", path / f"{stem}.npz"


def write_pair(config_path: Path, arrays_path: Path, config: dict[str, Any], arrays: dict[str, np.ndarray],
               owner: str) -> Path:
    """Write ``arrays`` (``.npz``) and then ``config`` (JSON) atomically, folders created; the config's path.

    The config is serialised first, so one that JSON cannot hold (an error naming ``owner``) leaves
    no file behind; the arrays go first, so a config on disk always has its arrays.
    """
    try:
        text = json.dumps(config, indent=1)
    except TypeError as exc:
        raise TypeError(f"{owner} cannot be saved: its parameters must be JSON-serialisable "
                        f"(frame hypotheses as str): {exc}") from None
    atomic_write(arrays_path, lambda f: np.savez(f, **arrays), parents=True)
    atomic_write(config_path, lambda f: f.write(text.encode("utf-8")), parents=True)
    return config_path


def read_config(config_path: Path, error: Any, fmt: str, version: int, what: str,
                missing: str = "") -> dict[str, Any]:
    """The JSON object in ``config_path``, checked to be of format ``fmt`` and version ``version``.

    ``what`` names the kind of config in the message ("a window-baseline config"); ``missing`` is
    added to the message of a file that does not exist (where its writer puts it).
    """
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(config_path, f"no such config file{f' ({missing})' if missing else ''}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(config_path, f"not a readable JSON config ({type(exc).__name__}: {exc})") from None
    if not isinstance(config, dict) or config.get("format") != fmt:
        got = config.get("format") if isinstance(config, dict) else type(config).__name__
        raise error(config_path, f"not {what} (expected format {fmt!r}, got {got!r})")
    if config.get("version") != version:
        raise error(config_path, f"format version {config.get('version')!r} is not supported "
                                 f"(this code reads {version})")
    return config


def read_arrays(config_path: Path, name: Any, error: Any) -> tuple[Path, dict[str, np.ndarray]]:
    """``(path, arrays)`` of the ``.npz`` file ``name`` that a config names; it must lie beside the config."""
    if not isinstance(name, str) or Path(name).name != name:
        raise error(config_path, f"the arrays file must lie beside the config; got {name!r}")
    arrays_path = config_path.parent / name
    try:
        with np.load(arrays_path, allow_pickle=False) as npz:
            return arrays_path, {key: npz[key] for key in npz.files}
    except FileNotFoundError:
        raise error(arrays_path, "no such arrays file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise error(arrays_path, f"not a readable .npz without pickled objects "
                                 f"({type(exc).__name__}: {exc})") from None
