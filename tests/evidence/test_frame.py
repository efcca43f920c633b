"""Frame: ordering, immutability, hashing, subset masks and their errors."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given

import evidence as ev
from evidence.exceptions import InvalidFrameError
from evidence.testing import strategies as evs


def test_basic_protocol():
    f = ev.Frame(["operating", "requesting"])
    assert len(f) == 2 and list(f) == ["operating", "requesting"] and f[1] == "requesting"
    assert f.index("operating") == 0 and "requesting" in f and "idle" not in f and 3 not in f
    assert f.size == 4 and f.full == 3
    assert repr(f) == "Frame(['operating', 'requesting'])"
    assert ev.Frame(f) == f


def test_order_matters_and_hash_follows_equality():
    a, b = ev.Frame(["x", "y"]), ev.Frame(["y", "x"])
    assert a != b and a == ev.Frame(("x", "y"))
    assert hash(a) == hash(ev.Frame(["x", "y"]))
    assert len({a, b, ev.Frame(["x", "y"])}) == 2
    assert a != ["x", "y"]


def test_immutable_and_picklable():
    f = ev.Frame(["a", "b"])
    with pytest.raises(AttributeError, match="immutable"):
        f.foo = 1
    with pytest.raises(AttributeError, match="immutable"):
        del f._hypotheses
    assert pickle.loads(pickle.dumps(f)) == f


@pytest.mark.parametrize("bad,match", [
    ([], "at least one hypothesis"),
    ("ab", "not a single string"),
    (["a", "b", "a"], r"'a' twice \(positions 0 and 2\)"),
    (["a", ""], "non-empty str"),
    (["a", 1], r"Got 1 \(int\) at position 1"),
    (5, "iterable of str"),
])
def test_invalid_frames(bad, match):
    with pytest.raises(InvalidFrameError, match=match):
        ev.Frame(bad)


def test_invalid_frame_is_value_error():
    with pytest.raises(ValueError):
        ev.Frame([])


def test_masks():
    f = ev.Frame(["a", "b", "c"])
    assert f.mask("b") == 2
    assert f.mask(("a", "c")) == 5 == f.mask(["c", "a", "c"]) == f.mask({"a", "c"})
    assert f.mask(()) == 0 and f.mask(f) == 7 and f.mask(6) == 6 and f.mask(np.int64(3)) == 3
    assert f.subset(5) == frozenset({"a", "c"}) and f.names(6) == ("b", "c")
    assert f.format(0) == "∅" and f.format(7) == "Ω" and f.format(5) == "{a, c}"
    assert ev.Frame(["only"]).format(1) == "{only}"


@pytest.mark.parametrize("bad,match", [
    ("d", r"'d' is not in Frame\(\['a', 'b', 'c'\]\)"),
    (("a", "z"), "'z' is not in"),
    (8, r"in \[0, 7\]. Got 8"),
    (-1, "Got -1"),
    (True, "bool"),
    (1.5, "float"),
    ([1, 2], "must contain names"),
])
def test_bad_subsets(bad, match):
    with pytest.raises(InvalidFrameError, match=match):
        ev.Frame(["a", "b", "c"]).mask(bad)


def test_other_frame_is_not_a_subset():
    with pytest.raises(InvalidFrameError, match="Cannot use"):
        ev.Frame(["a", "b"]).mask(ev.Frame(["a"]))


@given(evs.frames(1, 6))
def test_mask_subset_round_trip(f):
    for a in range(f.size):
        assert f.mask(f.subset(a)) == a
        assert f.mask(f.names(a)) == a
