"""The procedure graph the simulator draws its request order from."""

from __future__ import annotations

import numpy as np
import pytest

from context.workflow import INSTRUMENTS, Procedure, Step, abdominal_incision_closure


def test_procedure_counts_and_instruments():
    proc = abdominal_incision_closure()
    assert proc.request_range() == (13, 15)
    assert proc.expected_requests() == pytest.approx(14.0)
    used = {i for s in proc.steps.values() for i in s.instruments}
    assert used == set(INSTRUMENTS)


def test_sampled_orders_respect_precedence_and_vary():
    proc = abdominal_incision_closure()
    rng = np.random.default_rng(0)
    orders = set()
    for _ in range(200):
        steps = proc.sample_steps(rng)
        assert proc.is_valid_order(steps)
        assert steps[0] == "skin_incision" and steps[-1] == "skin_closure"
        orders.add(tuple(steps))
    assert len(orders) > 3                      # parallel branches give several orders
    counts = [len(proc.sample_requests(rng)) for _ in range(400)]
    assert set(counts) == {13, 14, 15}
    assert abs(np.mean(counts) - 14.0) < 0.15


def test_next_steps_and_instruments():
    proc = abdominal_incision_closure()
    assert proc.next_steps([]) == {"skin_incision"}
    assert proc.next_instruments(["skin_incision"]) == {"hemostat", "scissors"}
    assert not proc.is_valid_order(["skin_closure", "skin_incision"])


def test_bad_procedures_are_refused():
    with pytest.raises(ValueError, match="unknown instruments \\['laser'\\]"):
        Procedure("p", [Step("a", ("laser",), "cutting", 1.0)], [])
    with pytest.raises(ValueError, match="cycle"):
        Procedure("p", [Step("a", ("scalpel",), "cutting", 1.0),
                        Step("b", ("needle",), "suturing", 1.0)], [("a", "b"), ("b", "a")])
    with pytest.raises(ValueError, match="unknown step 'c'"):
        Procedure("p", [Step("a", ("scalpel",), "cutting", 1.0)], [("a", "c")])
