"""Hypothesis strategies for frames and (batched) masses.

Importing this module needs the ``hypothesis`` package (a test extra).

- :func:`frames` — small frames of distinct short names.
- :func:`batch_shapes` — the batch shapes the suite parametrises over.
- :func:`masses` — valid :class:`~evidence.Mass` objects, optionally batched,
  normalised, non-dogmatic, Bayesian or with few focal sets.
- :func:`sparse_masses` — the same masses as :class:`~evidence.SparseMass`,
  their slots shuffled, split into duplicates and padded with zero slots
  (the forms that mean the same mass).

The masses are built from positive weights on a drawn set of focal sets, so
they include exact zeros, tiny masses and masses with a single focal set, the
cases that break naïve implementations.

Examples
--------
>>> from hypothesis import given
>>> from evidence.testing import strategies as evs
>>> @given(evs.masses(batch_shape=(3,)))
... def test_sums_to_one(m):
...     assert m.batch_shape == (3,)
>>> test_sums_to_one()
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from evidence._frame import Frame
from evidence._mass import Mass

__all__ = ["frames", "batch_shapes", "masses", "sparse_masses", "BATCH_SHAPES"]

#: The batch shapes the test suite parametrises over.
BATCH_SHAPES: tuple[tuple[int, ...], ...] = ((), (3,), (2, 3))

_NAMES = st.text(alphabet="abcdefghijklmnopqrstuvwxyz", min_size=1, max_size=4)


def frames(min_size: int = 1, max_size: int = 4) -> st.SearchStrategy[Frame]:
    """Frames of ``min_size`` to ``max_size`` distinct lowercase names."""
    return st.lists(_NAMES, min_size=min_size, max_size=max_size, unique=True).map(Frame)


def batch_shapes() -> st.SearchStrategy[tuple[int, ...]]:
    """One of :data:`BATCH_SHAPES`."""
    return st.sampled_from(BATCH_SHAPES)


@st.composite
def _one_mass(draw: Any, frame: Frame, normalized: bool, nondogmatic: bool, bayesian: bool,
              max_focal: int | None) -> np.ndarray:
    n = len(frame)
    if bayesian:
        candidates = [1 << i for i in range(n)]
    else:
        candidates = list(range(0 if not normalized else 1, frame.size))
    limit = len(candidates) if max_focal is None else min(max_focal, len(candidates))
    focal = draw(st.lists(st.sampled_from(candidates), min_size=1, max_size=limit, unique=True))
    if nondogmatic and frame.full not in focal:
        focal.append(frame.full)
    weights = draw(st.lists(
        st.one_of(st.floats(1e-3, 1.0), st.sampled_from([1.0, 0.5, 0.25, 1e-6])),
        min_size=len(focal), max_size=len(focal)))
    values = np.zeros(frame.size)
    w = np.asarray(weights)
    values[focal] = w / w.sum()
    return values


@st.composite
def masses(draw: Any, frame: Frame | st.SearchStrategy[Frame] | None = None,
           batch_shape: tuple[int, ...] | st.SearchStrategy[tuple[int, ...]] = (),
           *, min_size: int = 1, max_size: int = 4, normalized: bool = True,
           nondogmatic: bool = False, bayesian: bool = False,
           max_focal: int | None = None) -> Mass:
    """Valid masses.

    Parameters
    ----------
    frame : Frame or strategy, optional
        The frame; drawn with :func:`frames` (``min_size``/``max_size``) if omitted.
    batch_shape : tuple or strategy, default ()
        E.g. ``(3,)``, or :func:`batch_shapes` to vary it.
    normalized : bool, default True
        ``m(∅) = 0``; ``False`` lets ∅ be a focal set.
    nondogmatic : bool, default False
        Ω always a focal set (``m(Ω) > 0``), as the cautious rule and
        decombination need.
    bayesian : bool, default False
        Only singletons as focal sets.
    max_focal : int, optional
        At most this many focal sets per batch position.
    """
    if frame is None:
        frame = draw(frames(min_size, max_size))
    elif isinstance(frame, st.SearchStrategy):
        frame = draw(frame)
    if isinstance(batch_shape, st.SearchStrategy):
        batch_shape = draw(batch_shape)
    batch_shape = tuple(batch_shape)
    count = int(np.prod(batch_shape)) if batch_shape else 1
    rows = [draw(_one_mass(frame, normalized, nondogmatic, bayesian, max_focal)) for _ in range(count)]
    values = np.stack(rows).reshape(batch_shape + (frame.size,))
    return Mass(frame, values)


@st.composite
def sparse_masses(draw: Any, frame: Frame | st.SearchStrategy[Frame] | None = None,
                  batch_shape: tuple[int, ...] | st.SearchStrategy[tuple[int, ...]] = (),
                  **kwargs: Any) -> Any:
    """Valid :class:`~evidence.SparseMass` objects: a drawn :func:`masses` in sparse form.

    The slots are drawn too: their order is shuffled, some masses are split
    over two slots of the same focal set (duplicates add up) and zero-valued
    slots with arbitrary focal sets pad the rows, so every representation of
    one mass is exercised. ``kwargs`` go to :func:`masses`. Use ``.to_dense()``
    for the dense mass it equals.
    """
    from evidence._sparse import SparseMass

    dense = draw(masses(frame, batch_shape, **kwargs))
    f = dense.frame
    rows = dense.values.reshape(-1, f.size)
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    split = draw(st.booleans())
    pad = draw(st.integers(0, 2))
    row_slots = []
    for row in rows:
        focal = [int(a) for a in np.flatnonzero(row)]
        vals = [float(row[a]) for a in focal]
        if split and focal:
            i = int(rng.integers(len(focal)))
            part = vals[i] * float(rng.uniform(0.1, 0.9))
            focal.append(focal[i])
            vals.append(vals[i] - part)
            vals[i] = part
        order = rng.permutation(len(focal))
        row_slots.append(([focal[i] for i in order], [vals[i] for i in order]))
    width = max(len(fv[0]) for fv in row_slots) + pad
    fo = np.zeros((len(rows), width), np.uint64)
    va = np.zeros((len(rows), width))
    for r, (fs, vs) in enumerate(row_slots):
        fo[r, :len(fs)] = fs
        va[r, :len(vs)] = vs
        fo[r, len(fs):] = rng.integers(0, f.size, width - len(fs))   # padding: any focal set, mass 0
    shape = dense.batch_shape + (width,)
    return SparseMass(f, fo.reshape(shape), va.reshape(shape))
