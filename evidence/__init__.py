"""evidence — a batched Dempster–Shafer engine over any finite frame.

The hub of earlyturn. A :class:`Frame` is an ordered, immutable set of
hypotheses; a :class:`Mass` holds one basic belief assignment per batch
position, with ``values.shape == batch_shape + (2**len(frame),)`` (subset <->
bitmask, bit i <-> ``frame[i]``); a :class:`SparseMass` holds the same as
focal sets (uint64 bitmasks) and their masses, for frames too large for
``2**n`` values (up to 64 hypotheses). Combination rules, transforms, discounting,
decisions, the evidence-source interface and registry, and the per-frame
fusion engine all live here. Nothing in this package knows about surgeons,
sensors or torch.

Public names are loaded on first use, so ``import evidence`` stays cheap and
never imports a plugin's heavy dependencies (type checkers see them through
the ``TYPE_CHECKING`` imports below). Every name here, the public submodules
(``sources``, ``fusion``, ``kernels``, ``testing``, ...) and their ``__all__``
are the API; a module with a leading underscore is private, and sources in
other packages never need one.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# public name -> submodule that defines it
_EXPORTS: dict[str, str] = {
    # frames and masses
    "Frame": "evidence._frame",
    "Mass": "evidence._mass",
    "SparseMass": "evidence._sparse",
    # combination and measures
    "combine": "evidence._rules",
    "conflict": "evidence._rules",
    "weight_of_conflict": "evidence._rules",
    "decombine": "evidence._rules",
    "RULES": "evidence._rules",
    "nonspecificity": "evidence._measures",
    "jousselme_distance": "evidence._measures",
    "conjunctive_weights": "evidence._measures",
    "from_conjunctive_weights": "evidence._measures",
    # decisions
    "decide": "evidence.decision",
    # sources, registry, fusion, dropout
    "EvidenceSource": "evidence.sources",
    "FunctionSource": "evidence.sources",
    "ConstantSource": "evidence.sources",
    "FusionState": "evidence.sources",
    "available_sources": "evidence._registry",
    "load_source": "evidence._registry",
    "register_source": "evidence._registry",
    "unregister_source": "evidence._registry",
    "get_source_class": "evidence._registry",
    "SourceInfo": "evidence._registry",
    "Fusion": "evidence.fusion",
    "Trace": "evidence._trace",
    "FrameResult": "evidence.fusion",
    "DropoutSchedule": "evidence.dropout",
    "dropout_mask": "evidence.dropout",
    # learned discounting (fitted on the fused output)
    "contextual_discount": "evidence.calibration",
    "FusionCalibrator": "evidence.calibration",
    # exceptions
    "EvidenceError": "evidence.exceptions",
    "InvalidFrameError": "evidence.exceptions",
    "InvalidMassError": "evidence.exceptions",
    "FrameMismatchError": "evidence.exceptions",
    "TotalConflictError": "evidence.exceptions",
    "DogmaticSourceError": "evidence.exceptions",
    "DenseLimitError": "evidence.exceptions",
    "NotFittedError": "evidence.exceptions",
    "PluginValidationError": "evidence.exceptions",
    "SourceNotFoundError": "evidence.exceptions",
}

if TYPE_CHECKING:  # pragma: no cover - what type checkers see; at run time the names load lazily
    from evidence._frame import Frame as Frame
    from evidence._mass import Mass as Mass
    from evidence._measures import (
        conjunctive_weights as conjunctive_weights, from_conjunctive_weights as from_conjunctive_weights,
        jousselme_distance as jousselme_distance, nonspecificity as nonspecificity)
    from evidence._registry import (
        available_sources as available_sources, get_source_class as get_source_class,
        load_source as load_source, register_source as register_source, SourceInfo as SourceInfo,
        unregister_source as unregister_source)
    from evidence._rules import (
        combine as combine, conflict as conflict, decombine as decombine, RULES as RULES,
        weight_of_conflict as weight_of_conflict)
    from evidence._sparse import SparseMass as SparseMass
    from evidence._trace import Trace as Trace
    from evidence.calibration import (
        contextual_discount as contextual_discount, FusionCalibrator as FusionCalibrator)
    from evidence.decision import decide as decide
    from evidence.dropout import dropout_mask as dropout_mask, DropoutSchedule as DropoutSchedule
    from evidence.exceptions import (
        DenseLimitError as DenseLimitError, DogmaticSourceError as DogmaticSourceError,
        EvidenceError as EvidenceError, FrameMismatchError as FrameMismatchError,
        InvalidFrameError as InvalidFrameError, InvalidMassError as InvalidMassError,
        NotFittedError as NotFittedError, PluginValidationError as PluginValidationError,
        SourceNotFoundError as SourceNotFoundError, TotalConflictError as TotalConflictError)
    from evidence.fusion import FrameResult as FrameResult, Fusion as Fusion
    from evidence.sources import (
        ConstantSource as ConstantSource, EvidenceSource as EvidenceSource, FunctionSource as FunctionSource,
        FusionState as FusionState)

_SUBMODULES = {"testing", "decision", "sources", "fusion", "dropout", "exceptions", "kernels", "files"}

__all__ = sorted(_EXPORTS) + sorted(_SUBMODULES)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value  # cache: later lookups skip this hook
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"evidence.{name}")
    raise AttributeError(f"module 'evidence' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
