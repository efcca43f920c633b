"""context.workflow_context.WorkflowContext and Procedure.next_after: the workflow as evidence."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from context.workflow import INSTRUMENTS, abdominal_incision_closure
from context.workflow_context import WorkflowContext, history_codes
from evidence import Frame, NotFittedError
from evidence.testing import check_source

FRAME = Frame(["operating", *INSTRUMENTS])
PROC = abdominal_incision_closure()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_every_sampled_request_is_in_the_workflows_set(seed):
    reqs = [i for _, i in PROC.sample_requests(np.random.default_rng(seed))]
    for j in range(len(reqs)):
        nxt = PROC.next_after(reqs[:j])
        assert nxt is not None and reqs[j] in nxt
    assert PROC.next_after(reqs) is not None


def test_next_after_worked_examples():
    assert PROC.next_after([]) == {"scalpel"}
    assert PROC.next_after(["scalpel"]) == {"hemostat", "scissors"}
    # the second hemostat is the optional step; scissors may come before or after it
    assert PROC.next_after(["scalpel", "hemostat"]) == {"hemostat", "scissors"}
    assert PROC.next_after(["needle"]) is None                 # no trial starts with a suture
    # a two-instrument step must be finished before another starts
    done = ["scalpel", "hemostat", "scissors", "retractor", "scalpel", "forceps", "scissors",
            "retractor", "needle"]
    assert PROC.next_after(done) == {"forceps"}


def _fitted(x, y):
    return WorkflowContext(frame=FRAME).fit(x, y)


def test_reliability_is_laplace_share_of_requests_that_follow_the_workflow():
    hist = history_codes(FRAME, [[], ["scalpel"], ["scalpel"], ["scalpel"], ["scalpel"]])
    x = hist[:, None, :]
    y = np.array([1, 5, 2, 4, 0])        # scalpel ok, scissors ok, hemostat ok, retractor not, bg
    src = _fitted(x, y)
    assert src.n_requests_ == 4
    assert src.reliability_ == pytest.approx((3 + 1) / (4 + 2))


@pytest.mark.parametrize("lead", [(), (3,), (2, 2)])
def test_masses_put_r_on_the_allowed_set_with_the_background(lead):
    src = _fitted(history_codes(FRAME, [["scalpel"]])[:, None, :], np.array([5]))
    hist = history_codes(FRAME, [["scalpel"]])[0]
    x = np.broadcast_to(hist, lead + (4, hist.size))
    m = src.evaluate(x)
    assert m.batch_shape == lead + (4,)
    allowed = FRAME.mask(("operating", "hemostat", "scissors"))
    np.testing.assert_allclose(m.values[..., allowed], src.reliability_)
    np.testing.assert_allclose(m.values[..., FRAME.full], 1 - src.reliability_)
    # the workflow says nothing about whether a request comes
    np.testing.assert_allclose(m.plausibility("operating"), 1.0)
    np.testing.assert_allclose(m.plausibility("needle"), 1 - src.reliability_)


def test_impossible_history_masked_frames_and_step():
    src = _fitted(history_codes(FRAME, [["scalpel"]])[:, None, :], np.array([5]))
    x = history_codes(FRAME, [["needle"], ["scalpel"]])[:, None, :].repeat(3, axis=1)
    mask = np.zeros((2, 3), bool)
    mask[1, 2] = True
    m = src.evaluate(x, mask=mask)
    np.testing.assert_allclose(m.values[0, :, FRAME.full], 1.0)       # vacuous: not a trial
    np.testing.assert_allclose(m.values[1, 2, FRAME.full], 1.0)       # masked: vacuous
    src.reset((2,))
    for t in range(3):
        s = src.step(x[:, t], dropped=mask[:, t])
        np.testing.assert_array_equal(s.values, m.values[:, t])   # exact: step and evaluate share _values, per row


def test_errors():
    with pytest.raises(TypeError, match="frame"):
        WorkflowContext(frame=None)
    src = WorkflowContext(frame=FRAME)
    with pytest.raises(NotFittedError, match="fit it first"):
        src.evaluate(np.full((1, 2, 1), -1))
    with pytest.raises(ValueError, match="instruments 1..6"):
        src.fit(np.array([[[9]]]), np.array([1]))
    with pytest.raises(ValueError, match="labels must be class indices"):
        src.fit(np.array([[[-1]]]), np.array([7]))
    with pytest.raises(ValueError, match="needs the delivered-instrument histories"):
        src.fit(None, np.array([1]))
    with pytest.raises(ValueError, match="not an instrument of the frame"):
        history_codes(FRAME, [["operating"]])


def test_conformance():
    src, kwargs = WorkflowContext.conformance_example()
    check_source(src, **kwargs)


def test_without_a_background_the_focal_set_is_the_allowed_instruments():
    frame = Frame(list(INSTRUMENTS))
    hist = history_codes(frame, [["scalpel"], ["scalpel"], []], background=False)
    src = WorkflowContext(frame=frame, background=False).fit(hist[:, None, :],
                                                             np.array([4, 0, 0]))
    assert src.n_requests_ == 3 and src.reliability_ == pytest.approx((2 + 1) / (3 + 2))
    m = src.evaluate(hist[:1, None, :])
    allowed = frame.mask(("hemostat", "scissors"))
    np.testing.assert_allclose(m.values[0, 0, allowed], src.reliability_)
    np.testing.assert_allclose(m.values[0, 0, frame.full], 1 - src.reliability_)
    with pytest.raises(ValueError, match="instruments 0..5"):
        src.evaluate(np.array([[[6]]]))
