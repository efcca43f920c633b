"""Writing files so that nothing partial is ever left behind.

:func:`atomic_write` is the one writer of the project's model, data and result
files (the fusion trace, the feature pipeline, the LSTM, the prefix-statistics
and EK-NN sources, segments files, recordings, XDF files, datasets' metadata,
reports, figures and replays): the bytes go to a temporary file in the
target's directory, which is renamed over the target only when the writing
succeeded. :func:`atomic_write_text` is the same for a whole text.

>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.txt"
>>> atomic_write(p, lambda f: f.write(b"hello")) == p, p.read_bytes()
(True, b'hello')
>>> atomic_write_text(p.parent / "new" / "y.tsv", "a\\tb\\n", parents=True).read_text()
'a\\tb\\n'
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "atomic_write_text"]

# the process's umask, read once (os.umask can only be read by setting it)
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any], *,
                 fsync: bool = False, parents: bool = False) -> Path:
    """Call ``write(f)`` on a binary file that becomes ``path`` only if it returns.

    Parameters
    ----------
    path : path-like
        The target, written as given (no suffix is appended).
    write : callable
        Called once with the open binary file (``np.savez(f, ...)``,
        ``torch.save(obj, f)``, ``fig.savefig(f, format="png")``, ``f.write(b)``).
    fsync : bool
        Flush the file to the disk before the rename (for files that must
        survive a power loss, such as a segments file hours of simulation went
        into); default False.
    parents : bool
        Create the missing parent directories first; default False.

    Returns
    -------
    Path
        ``Path(path)``.

    Notes
    -----
    On any exception (including KeyboardInterrupt) the temporary file is
    removed and ``path`` is left as it was. The temporary file is
    ``.NAME.*.tmp`` in the target's directory, so the rename never crosses a
    file system. The file gets the permissions ``open(path, "w")`` would give
    it: those of the file it replaces, else ``0o666`` less the umask (not the
    owner-only ``0o600`` of a temporary file).
    """
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            try:
                mode = os.stat(path).st_mode & 0o7777
            except FileNotFoundError:
                mode = 0o666 & ~_UMASK
            os.fchmod(f.fileno(), mode)
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8",
                      fsync: bool = False, parents: bool = False) -> Path:
    """Write ``text`` to ``path`` with :func:`atomic_write` (encoded, newlines as given).

    Newlines are written as they are in ``text`` (no ``\\r\\n`` translation on
    any platform), as ``open(path, "w", newline="")`` would. An encoding error
    leaves ``path`` as it was. Returns ``Path(path)``.
    """
    data = text.encode(encoding)
    return atomic_write(path, lambda f: f.write(data), fsync=fsync, parents=parents)
