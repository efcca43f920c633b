"""TaskProgress: the paper's formula, true vs expected length, streaming, errors."""

from __future__ import annotations

import numpy as np
import pytest

import evidence as ev
from context.task_progress import TaskProgress
from evidence.sources import FusionState

F = ev.Frame(["operating", "requesting"])


@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
def test_formula_with_true_lengths(lead):
    rng = np.random.default_rng(0)
    L = rng.integers(3, 9, size=lead)
    T = 10
    m = TaskProgress().evaluate(None, state=FusionState(lengths=L, batch_shape=lead + (T,)))
    t = np.arange(1, T + 1)
    expected = 0.4 + 0.2 * np.minimum(t / np.asarray(L)[..., None], 1.0)
    np.testing.assert_allclose(m.values[..., 2], expected)        # b_c(requesting) = a + step t/L
    np.testing.assert_allclose(m.values[..., 1], 1 - expected)    # b_c(operating) = 1 - b_c(requesting)
    np.testing.assert_array_equal(m.values[..., [0, 3]], 0.0)


def test_last_frame_of_a_segment_reaches_a_plus_slope():
    m = TaskProgress(a=0.3, slope=0.5).evaluate(None, state=FusionState(lengths=np.array(40), batch_shape=(40,)))
    assert m.values[-1, 2] == pytest.approx(0.8)
    assert m.values[3, 2] == pytest.approx(0.3 + 0.5 * 4 / 40)  # tau = 0.1 after ceil(0.1 * 40) = 4 frames


def test_expected_length_ignores_the_true_length():
    tp = TaskProgress(expected_length=20)
    a = tp.evaluate(None, state=FusionState(lengths=np.array(5), batch_shape=(30,)))
    b = tp.evaluate(None, state=FusionState(batch_shape=(30,)))
    np.testing.assert_array_equal(a.values, b.values)   # exact: the same code on the same expected length and shape
    assert b.values[19, 2] == pytest.approx(0.6) and b.values[29, 2] == pytest.approx(0.6)


def test_offset_and_step_agree_with_batch():
    tp = TaskProgress(expected_length=12)
    whole = tp.evaluate(None, state=FusionState(batch_shape=(2, 12)))
    tail = tp.evaluate(None, state=FusionState(batch_shape=(2, 5), offset=7))
    np.testing.assert_allclose(tail.values, whole.values[:, 7:])
    tp.reset((2,))
    steps = [tp.step(None, state=FusionState(t=t, batch_shape=(2,))).values for t in range(12)]
    np.testing.assert_allclose(np.stack(steps, axis=1), whole.values)


def test_other_frames_put_the_rest_on_the_complement():
    f = ev.Frame(["idle", "operating", "requesting"])
    m = TaskProgress(frame=f).evaluate(None, state=FusionState(lengths=np.array(2), batch_shape=(2,)))
    assert m[1].to_dict() == {frozenset({"requesting"}): pytest.approx(0.6),
                              frozenset({"idle", "operating"}): pytest.approx(0.4)}


@pytest.mark.parametrize("kw, match", [
    ({"a": 1.2}, "must lie in \\[0, 1\\]"),
    ({"a": 0.9, "slope": 0.2}, "a \\+ slope = 1.1"),
    ({"hypothesis": "nope"}, "'hypothesis' parameter of TaskProgress"),
    ({"expected_length": 0}, "'expected_length' parameter"),
    ({"a": float("nan")}, "'a' parameter of TaskProgress must be a finite number"),
])
def test_parameter_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        TaskProgress(**kw)


def test_missing_lengths_says_what_to_do():
    with pytest.raises(ValueError, match="needs the segment lengths L.*expected_length"):
        TaskProgress().evaluate(None, state=FusionState(batch_shape=(4,)))
    with pytest.raises(ValueError, match="lengths must have the lead shape \\(2,\\)"):
        TaskProgress().evaluate(None, state=FusionState(lengths=np.array([3, 4, 5]), batch_shape=(2, 4)))
