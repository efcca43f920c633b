"""TemporalRecursion: the paper's undiscounted recursion, discount/decay, and lock-in."""

from __future__ import annotations

import numpy as np
import pytest

import evidence as ev
from context.recursion import TemporalRecursion
from evidence.fusion import Fusion
from evidence.sources import FunctionSource, FusionState

F = ev.Frame(["operating", "requesting"])


def bayes(p):
    p = p[..., 0]
    return np.stack([0 * p, 1 - p, p, 0 * p], axis=-1)


def test_paper_recursion_is_the_previous_mass_unchanged():
    prev = ev.Mass(F, [[0, 0, 0, 1.0], [0, 0.3, 0.7, 0], [0, 0.1, 0.2, 0.7]])
    rec = TemporalRecursion()
    assert rec.passthrough
    np.testing.assert_array_equal(rec.evaluate(state=FusionState(previous=prev)).values, prev.values)
    assert rec.step(None, state=FusionState(t=0, previous=None, batch_shape=(2,))).values.tolist() == [[0, 0, 0, 1.0]] * 2


def test_discount_and_half_life():
    prev = ev.Mass(F, [0, 0.3, 0.7, 0])
    out = TemporalRecursion(reliability=0.5).step(None, state=FusionState(t=3, previous=prev))
    np.testing.assert_allclose(out.values, [0, 0.15, 0.35, 0.5])
    assert TemporalRecursion.with_half_life(10).reliability == pytest.approx(0.5 ** 0.1)
    assert TemporalRecursion.with_half_life(float("inf")).passthrough
    with pytest.raises(ValueError, match="'reliability' parameter of TemporalRecursion"):
        TemporalRecursion(reliability=1.5)
    with pytest.raises(ValueError, match="'half_life'"):
        TemporalRecursion.with_half_life(0)


def test_undiscounted_recursion_locks_in_and_discount_lets_evidence_through():
    # 60 frames of p(requesting) = 0.7, then 20 frames of 0.2: the paper's recursion is still
    # certain of "requesting"; a discounted one follows the new evidence.
    x = np.r_[np.full(60, 0.7), np.full(20, 0.2)][:, None]
    src = FunctionSource("s", F, bayes)
    locked = Fusion(F, [src, TemporalRecursion()]).run({"s": x})
    decayed = Fusion(F, [src, TemporalRecursion(reliability=0.8)]).run({"s": x})
    assert locked.decision[-1] == 1 and locked.belief("requesting")[-1] > 0.999
    assert decayed.decision[-1] == 0 and decayed.belief("operating")[-1] > 0.7


def test_wrong_previous_is_refused():
    with pytest.raises(TypeError, match="state.previous must be a Mass or SparseMass on"):
        TemporalRecursion().step(None, state=FusionState(t=1, previous=ev.Mass.vacuous(ev.Frame(["a", "b", "c"]))))
    with pytest.raises(ValueError, match="batch shape \\(2,\\)"):
        TemporalRecursion().step(None, state=FusionState(t=1, previous=ev.Mass.vacuous(F, (3,)), batch_shape=(2,)))
