"""The one way :mod:`evidence` retires a public name: a warning that says the new one.

A renamed method, function or option value keeps its old spelling for one
release as an alias that emits :class:`DeprecationWarning` and otherwise does
exactly what the new name does (same arguments, same result);
``docs/decisions.md`` lists the renames and why.
"""

from __future__ import annotations

import warnings

__all__ = ["warn_renamed"]


def warn_renamed(old: str, new: str, *, stacklevel: int = 3,
                 same: str = "same arguments, same result") -> None:
    """Warn that ``old`` is deprecated in favour of ``new``.

    ``stacklevel=3`` blames the caller of the function that calls this one
    (the user's line that spelled the old name).
    """
    warnings.warn(f"{old} is deprecated and will be removed in the next release; use {new} "
                  f"instead ({same}).", DeprecationWarning, stacklevel=stacklevel)
