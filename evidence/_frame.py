"""The frame of discernment: an ordered, immutable set of named hypotheses.

A :class:`Frame` fixes the correspondence between subsets and bitmasks that
every array in :mod:`evidence` relies on: hypothesis ``frame[i]`` is bit ``i``,
so the subset ``{frame[0], frame[2]}`` is the integer ``0b101 = 5`` and the
whole frame Ω is ``2**n - 1``. This module knows nothing about masses.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Iterator
from typing import Any

from evidence.exceptions import InvalidFrameError

__all__ = ["Frame", "SubsetLike"]

#: Anything :meth:`Frame.mask` understands: a hypothesis name, an iterable of
#: names (``()`` is the empty set), an integer bitmask, or a frame (Ω).
SubsetLike = Any

EMPTY_SYMBOL = "∅"
OMEGA_SYMBOL = "Ω"


class Frame:
    """An ordered, immutable, hashable frame of discernment.

    Parameters
    ----------
    hypotheses : iterable of str
        The mutually exclusive and exhaustive hypotheses, in order. Order is
        significant: ``frame[i]`` is bit ``i`` of every subset mask, so two
        frames with the same names in another order are different frames.

    Raises
    ------
    InvalidFrameError
        If the frame is empty, a hypothesis is not a non-empty string, or a
        name appears twice.

    Notes
    -----
    A frame of ``n`` hypotheses has ``2**n`` subsets; the dense masses of
    :class:`evidence.Mass` store one value per subset (see the dense limit in
    :mod:`evidence._fmt`). The frame itself may be larger than that limit.

    References
    ----------
    .. [1] G. Shafer, *A Mathematical Theory of Evidence*, Princeton
       University Press, 1976, ch. 2 (frames of discernment).

    Examples
    --------
    >>> f = Frame(["operating", "requesting"])
    >>> f
    Frame(['operating', 'requesting'])
    >>> len(f), f.index("requesting"), f[0]
    (2, 1, 'operating')
    >>> f.mask("requesting"), f.mask(("operating", "requesting")), f.mask(())
    (2, 3, 0)
    >>> f.format(3), f.format(2), f.format(0)
    ('Ω', '{requesting}', '∅')
    """

    __slots__ = ("_hypotheses", "_index", "_hash")

    def __init__(self, hypotheses: Iterable[str]) -> None:
        if isinstance(hypotheses, str):
            raise InvalidFrameError(
                "The 'hypotheses' parameter of Frame must be an iterable of names, "
                f"not a single string. Got {hypotheses!r}; did you mean [{hypotheses!r}]?")
        if isinstance(hypotheses, Frame):
            names = hypotheses.hypotheses
        else:
            try:
                names = tuple(hypotheses)
            except TypeError:
                raise InvalidFrameError(
                    "The 'hypotheses' parameter of Frame must be an iterable of str. "
                    f"Got {type(hypotheses).__name__} {hypotheses!r} instead.") from None
        if not names:
            raise InvalidFrameError(
                "The 'hypotheses' parameter of Frame must name at least one hypothesis. "
                "Got an empty frame.")
        index: dict[str, int] = {}
        for i, h in enumerate(names):
            if not isinstance(h, str) or not h:
                raise InvalidFrameError(
                    "Every hypothesis of a Frame must be a non-empty str. "
                    f"Got {h!r} ({type(h).__name__}) at position {i}.")
            if h in index:
                raise InvalidFrameError(
                    f"Frame hypotheses must be distinct. Got {h!r} twice "
                    f"(positions {index[h]} and {i}) in {list(names)!r}.")
            index[h] = i
        object.__setattr__(self, "_hypotheses", names)
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "_hash", hash(("evidence.Frame", names)))

    # -- immutability and pickling -------------------------------------------
    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"Frame is immutable; cannot set {name!r}")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"Frame is immutable; cannot delete {name!r}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (Frame, (list(self._hypotheses),))

    # -- sequence protocol ------------------------------------------------------
    @property
    def hypotheses(self) -> tuple[str, ...]:
        """The hypotheses in frame order."""
        return self._hypotheses

    def __len__(self) -> int:
        return len(self._hypotheses)

    def __iter__(self) -> Iterator[str]:
        return iter(self._hypotheses)

    def __getitem__(self, i: int) -> str:
        return self._hypotheses[i]

    def __contains__(self, h: object) -> bool:
        return isinstance(h, str) and h in self._index

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        return self._hypotheses == other._hypotheses

    def __hash__(self) -> int:
        return self._hash

    def __repr__(self) -> str:
        return f"Frame({list(self._hypotheses)!r})"

    # -- subsets ------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Number of subsets, ``2**len(self)`` (the length of a mass's last axis)."""
        return 1 << len(self._hypotheses)

    @property
    def full(self) -> int:
        """Bitmask of Ω, the whole frame: ``2**n - 1``."""
        return (1 << len(self._hypotheses)) - 1

    def index(self, hypothesis: str) -> int:
        """Position of ``hypothesis`` in the frame (its bit number).

        Raises
        ------
        InvalidFrameError
            If the name is not in the frame.
        """
        try:
            return self._index[hypothesis]
        except (KeyError, TypeError):
            raise InvalidFrameError(
                f"Hypothesis {hypothesis!r} is not in {self!r}.") from None

    def mask(self, subset: SubsetLike) -> int:
        """Bitmask of a subset given by name(s).

        Parameters
        ----------
        subset : str, iterable of str, int, or Frame
            A hypothesis name (a singleton), any iterable of names (``()`` is
            the empty set, duplicates are ignored), an integer bitmask in
            ``[0, 2**n)`` (returned as is), or a frame equal to this one (Ω).

        Returns
        -------
        int
            The bitmask, bit ``i`` set iff ``self[i]`` is in the subset.

        Raises
        ------
        InvalidFrameError
            If a name is not in the frame, a bitmask is out of range, or the
            argument is of another type.
        """
        if isinstance(subset, str):
            return 1 << self.index(subset)
        if isinstance(subset, bool):
            raise InvalidFrameError(
                f"A subset of {self!r} must be a name, names or a bitmask. Got the bool {subset!r}.")
        if isinstance(subset, numbers.Integral):
            value = int(subset)
            if not 0 <= value <= self.full:
                raise InvalidFrameError(
                    f"A subset bitmask of {self!r} must be in [0, {self.full}]. Got {value}.")
            return value
        if isinstance(subset, Frame):
            if subset != self:
                raise InvalidFrameError(f"Cannot use {subset!r} as a subset of {self!r}.")
            return self.full
        try:
            items = iter(subset)
        except TypeError:
            raise InvalidFrameError(
                f"A subset of {self!r} must be a hypothesis name, an iterable of names or a "
                f"bitmask. Got {type(subset).__name__} {subset!r}.") from None
        out = 0
        for h in items:
            if not isinstance(h, str):
                raise InvalidFrameError(
                    f"A subset of {self!r} given as an iterable must contain names (str). "
                    f"Got {h!r} ({type(h).__name__}) in {subset!r}.")
            out |= 1 << self.index(h)
        return out

    def subset(self, mask: int) -> frozenset[str]:
        """The names in the subset with bitmask ``mask``."""
        mask = self.mask(int(mask))
        return frozenset(h for i, h in enumerate(self._hypotheses) if mask >> i & 1)

    def names(self, mask: int) -> tuple[str, ...]:
        """The names in the subset with bitmask ``mask``, in frame order."""
        mask = self.mask(int(mask))
        return tuple(h for i, h in enumerate(self._hypotheses) if mask >> i & 1)

    def format(self, mask: int) -> str:
        """Human-readable subset: ``∅``, ``Ω``, or ``{a, b}`` in frame order."""
        mask = self.mask(int(mask))
        if mask == 0:
            return EMPTY_SYMBOL
        if mask == self.full and len(self) > 1:
            return OMEGA_SYMBOL
        return "{" + ", ".join(self.names(mask)) + "}"
