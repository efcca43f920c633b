"""Finding evidence sources by name: the entry-point group ``evidence.sources``.

Built-in and third-party sources register the same way, with one line in
their distribution's ``pyproject.toml``::

    [project.entry-points."evidence.sources"]
    my_source = "my_package.module:MySource"

:func:`available_sources` lists what is registered, and which distribution
provided each, *without importing anything* (so ``import evidence`` and a
listing never import torch). :func:`load_source` imports the one asked for,
checks it against the interface (:func:`evidence.sources.interface_problems`)
and builds it. :func:`register_source` adds a source at run time (tests,
notebooks), checked at once.

This module only finds and validates sources; it does not run them.

References
----------
.. [1] pluggy, ``PluginManager.load_setuptools_entrypoints`` and
   ``_verify_hook``: entry-point discovery and validation at registration.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
from dataclasses import dataclass
from typing import Any

from evidence.exceptions import PluginValidationError, SourceNotFoundError

__all__ = ["GROUP", "SourceInfo", "available_sources", "load_source", "register_source",
           "unregister_source", "get_source_class"]

#: The entry-point group every evidence source is found through.
GROUP = "evidence.sources"

# sources registered at run time: name -> (class or "module:attr" target, provider label)
_RUNTIME: dict[str, tuple[Any, str]] = {}


@dataclass(frozen=True)
class SourceInfo:
    """One registered source, as listed by :func:`available_sources` (nothing imported).

    Attributes
    ----------
    name : str
        The registered name, as passed to :func:`load_source`.
    target : str
        ``"module:attr"`` of the class.
    distribution : str or None
        The distribution whose metadata declared the entry point, or
        ``"<runtime>"`` for :func:`register_source`, or None when the
        metadata does not say.
    alternatives : tuple of str
        Other targets that distributions declared under the same name
        (non-empty means :func:`load_source` refuses the name as ambiguous).
    """

    name: str
    target: str
    distribution: str | None
    alternatives: tuple[str, ...] = ()

    def __repr__(self) -> str:
        alt = f", alternatives={list(self.alternatives)!r}" if self.alternatives else ""
        return f"SourceInfo({self.name!r} -> {self.target!r} from {self.distribution!r}{alt})"


def _entry_points() -> list[Any]:
    # looked up at call time so that tests can fake importlib.metadata.entry_points
    eps = importlib.metadata.entry_points(group=GROUP)
    return list(eps)


def _dist_name(ep: Any) -> str | None:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return None
    name = getattr(dist, "name", None)
    if name is None:
        meta = getattr(dist, "metadata", None)
        name = meta["Name"] if meta is not None else None
    return name


def _target_of(obj: Any) -> str:
    if isinstance(obj, str):
        return obj
    return f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"


def _collect() -> dict[str, tuple[SourceInfo, Any]]:
    """name -> (info, loader) where loader is an entry point, a class or a target string."""
    found: dict[str, tuple[SourceInfo, Any]] = {}
    for ep in _entry_points():
        name, target, dist = ep.name, ep.value, _dist_name(ep)
        if name in found:
            info, loader = found[name]
            if target == info.target or target in info.alternatives:
                continue  # the same declaration seen twice (e.g. two metadata copies)
            found[name] = (SourceInfo(name, info.target, info.distribution,
                                      info.alternatives + (f"{target} (from {dist})",)), loader)
            continue
        found[name] = (SourceInfo(name, target, dist), ep)
    for name, (obj, provider) in _RUNTIME.items():
        found[name] = (SourceInfo(name, _target_of(obj), provider), obj)
    return found


def available_sources() -> dict[str, SourceInfo]:
    """Every registered evidence source, by name, without importing any of them.

    Returns
    -------
    dict of str to SourceInfo
        Sorted by name. Entry points of the group ``evidence.sources`` of every
        installed distribution, plus those added by :func:`register_source`.

    Examples
    --------
    >>> srcs = available_sources()
    >>> srcs["constant"].target, srcs["constant"].distribution
    ('evidence.sources:ConstantSource', 'earlyturn')
    """
    return {name: info for name, (info, _) in sorted(_collect().items())}


def _import_target(name: str, target: str) -> Any:
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise PluginValidationError(name, f"target {target!r} must have the form 'module:attr'")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def get_source_class(name: str) -> type:
    """Import and validate the class registered as ``name`` (without building it).

    Raises
    ------
    SourceNotFoundError
        If nothing is registered under ``name`` (the message lists what is).
    PluginValidationError
        If the name is ambiguous, or the class does not meet the interface
        (the message names the plugin and what is missing).
    ImportError
        If the plugin's module fails to import (with a note naming the plugin).
    """
    found = _collect()
    if name not in found:
        names = sorted(found)
        close = difflib.get_close_matches(name, names, n=3)
        hint = f" Did you mean {', '.join(map(repr, close))}?" if close else ""
        raise SourceNotFoundError(f"No evidence source is registered under {name!r}.{hint} "
                                  f"Registered: {', '.join(names) or '(none)'}.")
    info, loader = found[name]
    if info.alternatives:
        raise PluginValidationError(name, f"the name is declared by more than one distribution: "
                                          f"{info.target} (from {info.distribution}) and "
                                          f"{', '.join(info.alternatives)}; uninstall one of them")
    try:
        if isinstance(loader, str):
            obj = _import_target(name, loader)
        elif isinstance(loader, type):
            obj = loader
        else:
            obj = loader.load()
    except ImportError as exc:
        exc.add_note(f"while loading the evidence source {name!r} from {info.target} "
                     f"(distribution {info.distribution})")
        raise
    except AttributeError as exc:
        raise PluginValidationError(name, f"{info.target} names nothing importable: {exc}") from exc
    _validate(name, obj)
    return obj


def _validate(name: str, obj: Any) -> None:
    from evidence.sources import interface_problems
    problems = interface_problems(obj)
    if problems:
        raise PluginValidationError(name, f"{_target_of(obj)} does not meet the evidence-source "
                                          "interface: " + "; ".join(problems))


def load_source(name: str, /, **params: Any) -> Any:
    """Build the source registered as ``name`` with the given constructor parameters.

    Parameters
    ----------
    name : str
        A name listed by :func:`available_sources`.
    **params
        Passed verbatim to the class's constructor.

    Returns
    -------
    EvidenceSource

    Raises
    ------
    SourceNotFoundError, PluginValidationError, ImportError
        As for :func:`get_source_class`.

    Examples
    --------
    >>> from evidence._frame import Frame
    >>> src = load_source("constant", name="prior", frame=Frame(["a", "b"]), mass=[0, 0.2, 0, 0.8])
    >>> type(src).__name__, src.name
    ('ConstantSource', 'prior')
    """
    return get_source_class(name)(**params)


def register_source(name: str, cls: Any = None, *, replace: bool = False) -> Any:
    """Register a source class (or a ``"module:attr"`` target) under ``name`` at run time.

    A class is checked against the interface at once; a target string is
    checked when first loaded. Usable as a decorator: ``@register_source("x")``.

    Parameters
    ----------
    name : str
        The registered name.
    cls : type or str, optional
        The class, or ``"module:attr"``. Omitted: returns a decorator.
    replace : bool, default False
        Allow replacing a name that is already registered.

    Returns
    -------
    The class (so that the decorator form leaves it unchanged), or the decorator.

    Raises
    ------
    PluginValidationError
        If the class does not meet the interface, or ``name`` is taken and
        ``replace`` is False.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"The 'name' parameter of register_source must be a non-empty str. Got {name!r}.")
    if cls is None:
        def decorator(c: Any) -> Any:
            return register_source(name, c, replace=replace)
        return decorator
    if not isinstance(cls, str):
        _validate(name, cls)
    if not replace:
        found = _collect()
        if name in found:
            info = found[name][0]
            raise PluginValidationError(name, f"the name is already registered ({info.target} from "
                                              f"{info.distribution}); pass replace=True to override")
    _RUNTIME[name] = (cls, "<runtime>")
    return cls


def unregister_source(name: str) -> None:
    """Remove a source added by :func:`register_source` (entry points cannot be removed).

    Raises
    ------
    SourceNotFoundError
        If ``name`` was not registered at run time.
    """
    if name not in _RUNTIME:
        raise SourceNotFoundError(f"{name!r} was not registered with register_source(); "
                                  f"run-time registrations: {sorted(_RUNTIME) or '(none)'}.")
    del _RUNTIME[name]

