"""The source interface and its test doubles, and the conformance kit catching broken sources."""

from __future__ import annotations

import pickle
import unittest

import numpy as np
import pytest

import evidence as ev
from evidence.exceptions import InvalidMassError, NotFittedError
from evidence.sources import (
    ConstantSource,
    EvidenceSource,
    FunctionSource,
    FusionState,
    interface_problems,
)
from evidence.testing import CHECKS, CheckResult, check_source, source_checks

F = ev.Frame(["operating", "requesting"])
LEADS = [(), (3,), (2, 3)]


def bayes(p):
    p = p[..., 0]
    return np.stack([0 * p, 1 - p, p, 0 * p], axis=-1)


def running_mean(x):
    """Causal, not pointwise: p(requesting) is the mean of channel 0 so far."""
    p = np.cumsum(x[..., 0], axis=-1) / np.arange(1, x.shape[-2] + 1)
    return np.stack([0 * p, 1 - p, p, 0 * p], axis=-1)


# -- FunctionSource -----------------------------------------------------------------------------
@pytest.mark.parametrize("lead", LEADS)
@pytest.mark.parametrize("vectorized", [False, True])
def test_function_source_lead_shapes(lead, vectorized):
    x = np.random.default_rng(0).uniform(size=lead + (5, 1))
    m = FunctionSource("s", F, bayes, vectorized=vectorized).evaluate(x)
    assert m.batch_shape == lead + (5,)
    np.testing.assert_allclose(m.values[..., 2], x[..., 0])


def test_function_source_loops_over_lead_when_not_vectorized():
    calls = []

    def fn(x):
        calls.append(x.shape)
        return bayes(x)

    FunctionSource("s", F, fn).evaluate(np.full((2, 3, 4, 1), 0.5))
    assert calls == [(4, 1)] * 6


def test_function_source_mask_overrides_nan_output():
    x = np.array([[0.2], [np.nan], [0.9]])
    m = FunctionSource("s", F, bayes).evaluate(x, mask=np.array([False, True, False]))
    np.testing.assert_allclose(m.values, [[0, 0.8, 0.2, 0], [0, 0, 0, 1], [0, 0.1, 0.9, 0]])


def test_function_source_causal_streaming_keeps_history():
    src = FunctionSource("s", F, running_mean, pointwise=False)
    x = np.random.default_rng(1).uniform(size=(6, 1))
    src.reset(())
    steps = [src.step(x[t]).values for t in range(6)]
    np.testing.assert_allclose(steps, src.evaluate(x).values)
    assert check_source(src, x).ok


def test_function_source_errors_name_the_source():
    with pytest.raises(InvalidMassError, match="FunctionSource 's': fn must return mass values of shape \\(3, 4\\)"):
        FunctionSource("s", F, lambda x: np.zeros((3, 3))).evaluate(np.zeros((3, 1)))
    with pytest.raises(TypeError, match="'fn' parameter of FunctionSource must be callable"):
        FunctionSource("s", F, 3)
    with pytest.raises(TypeError, match="'frame' parameter of FunctionSource"):
        FunctionSource("s", ["a"], bayes)
    with pytest.raises(ValueError, match="needs an input array"):
        FunctionSource("s", F, bayes).evaluate(None)
    with pytest.raises(InvalidMassError):
        FunctionSource("s", F, lambda x: np.full(x.shape[:-1] + (4,), 0.5)).evaluate(np.zeros((2, 1)))


def test_function_source_accepts_mass_output_on_its_frame():
    src = FunctionSource("s", F, lambda x: ev.Mass.vacuous(F, x.shape[:1]))
    assert src.evaluate(np.zeros((3, 1))).batch_shape == (3,)
    other = FunctionSource("s", F, lambda x: ev.Mass.vacuous(ev.Frame(["a", "b"]), x.shape[:1]))
    with pytest.raises(ev.FrameMismatchError):
        other.evaluate(np.zeros((3, 1)))


# -- ConstantSource -----------------------------------------------------------------------------
@pytest.mark.parametrize("mass", [
    {"requesting": 0.3, ("operating", "requesting"): 0.7},
    [0.0, 0.0, 0.3, 0.7],
    ev.Mass.from_dict(F, {"requesting": 0.3, ("operating", "requesting"): 0.7}),
])
@pytest.mark.parametrize("lead", LEADS)
def test_constant_source_forms_and_shapes(mass, lead):
    src = ConstantSource("c", F, mass)
    m = src.evaluate(None, state=FusionState(batch_shape=lead + (4,)))
    assert m.batch_shape == lead + (4,)
    np.testing.assert_allclose(m.values, np.broadcast_to([0, 0, 0.3, 0.7], lead + (4, 4)))
    assert src.evaluate(np.zeros(lead + (4, 2))).batch_shape == lead + (4,)


def test_constant_source_errors():
    with pytest.raises(InvalidMassError, match="must have 4 values"):
        ConstantSource("c", F, [0.5, 0.5])
    with pytest.raises(InvalidMassError, match="sum to 1"):
        ConstantSource("c", F, [0, 0.5, 0.6, 0])
    with pytest.raises(ev.FrameMismatchError, match="source's frame"):
        ConstantSource("c", F, ev.Mass.vacuous(ev.Frame(["a"])))
    with pytest.raises(ValueError, match="batch_shape"):
        ConstantSource("c", F, [0, 0, 0, 1.0]).evaluate(None)


# -- the base -------------------------------------------------------------------------------------
def test_params_clone_and_repr():
    src = FunctionSource("s", F, bayes, vectorized=True)
    assert src.get_params() == {"name": "s", "frame": F, "fn": bayes, "event_ndim": 1,
                                "vectorized": True, "pointwise": True}
    c = src.clone()
    assert c is not src and c.get_params()["vectorized"] is True
    assert repr(src).startswith("FunctionSource(name='s', fn=<function bayes")
    assert repr(ConstantSource("c", F, [0, 0, 0, 1.0])) == "ConstantSource(name='c', mass=[0, 0, 0, 1.0])"


def test_interface_problems_reports_each_missing_ability():
    class Learner(EvidenceSource):
        learned = True
        stochastic = True

        def __init__(self, name="l"):
            self.name = name

        def evaluate(self, x):
            return None

    assert interface_problems(Learner) == [
        "evaluate() does not accept the keyword argument 'mask'",
        "evaluate() does not accept the keyword argument 'state'",
        "declares learned = True but does not implement fit()",
        "declares stochastic = True but __init__ has no 'seed' parameter",
    ]
    assert interface_problems(ConstantSource) == []
    assert interface_problems(len) == ["must be a class, got builtin_function_or_method <built-in function len>"]


def test_every_attribute_the_fusion_reads_is_declared_with_a_default_and_documented():
    import evidence.sources as sources
    declared = [a for a in sources.ATTRIBUTES if a not in ("name", "frame")]
    assert set(sources.ABILITIES) <= set(declared)
    for attr in declared:
        assert attr in vars(EvidenceSource), attr  # on the base class itself, so plugins inherit it
        assert f"``{attr} = {getattr(EvidenceSource, attr)!r}``" in sources.__doc__, attr  # the module table
    assert EvidenceSource.event_ndim == 1 and EvidenceSource.passthrough is False
    assert EvidenceSource.previous_reliability is None
    assert {"name", "frame"} <= set(EvidenceSource.__annotations__)


# -- the conformance kit catches what is wrong ---------------------------------------------------------
class _Base(EvidenceSource):
    streaming = True

    def __init__(self, name: str = "bad", frame: ev.Frame = F) -> None:
        self.name, self.frame = name, frame

    def _vals(self, x):
        return bayes(np.clip(x, 0, 1))

    def evaluate(self, x, *, mask=None, state=None):
        v = self._vals(np.asarray(x))
        if mask is not None:
            v = np.where(np.asarray(mask)[..., None], [0, 0, 0, 1.0], v)
        return ev.Mass(self.frame, v)

    def reset(self, lead=()):
        pass

    def step(self, x_t, *, dropped=False, state=None):
        return self.evaluate(np.asarray(x_t)[..., None, :], mask=np.asarray(dropped)[..., None])[..., 0]


class Mutates(_Base):
    def evaluate(self, x, *, mask=None, state=None):
        x[...] = np.clip(x, 0, 1)
        return super().evaluate(x, mask=mask, state=state)


class StepMutates(_Base):
    def step(self, x_t, *, dropped=False, state=None):
        x_t[...] = 0.5
        return super().step(x_t, dropped=dropped, state=state)


class IgnoresMask(_Base):
    def evaluate(self, x, *, mask=None, state=None):
        return super().evaluate(x)


class StreamsDifferently(_Base):
    def step(self, x_t, *, dropped=False, state=None):
        return super().step(1 - np.asarray(x_t), dropped=dropped, state=state)


class WrongShape(_Base):
    def evaluate(self, x, *, mask=None, state=None):
        return super().evaluate(x, mask=mask)[..., :-1]


class Stateful(_Base):
    calls = 0

    def evaluate(self, x, *, mask=None, state=None):
        type(self).calls += 1
        return super().evaluate(x * 0 + (0.2 if type(self).calls % 2 else 0.8), mask=mask)


class RenamesParam(_Base):
    def __init__(self, name: str = "bad", frame: ev.Frame = F, gain: float = 1.0) -> None:
        super().__init__(name, frame)
        self._gain = gain


class Unpicklable(_Base):
    def __init__(self, name: str = "bad", frame: ev.Frame = F) -> None:
        super().__init__(name, frame)
        self.fn = lambda v: v


class LeadBlind(_Base):
    def evaluate(self, x, *, mask=None, state=None):
        x = np.asarray(x)
        flat = x.reshape(-1, x.shape[-1])
        out = super().evaluate(flat[: x.shape[-2]], mask=None if mask is None else np.asarray(mask).reshape(-1)[: x.shape[-2]])
        return out.broadcast_to(x.shape[:-1])


@pytest.mark.parametrize("cls, check", [
    (Mutates, "input_not_modified"),
    (StepMutates, "input_not_modified"),
    (IgnoresMask, "mask_gives_vacuous"),
    (StreamsDifferently, "streaming_equals_batch"),
    (WrongShape, "valid_mass"),
    (Stateful, "repeatable"),
    (RenamesParam, "clone_params"),
    (Unpicklable, "pickle_roundtrip"),
    (LeadBlind, "lead_batch"),
])
def test_check_source_catches_each_kind_of_bug(cls, check):
    x = np.random.default_rng(0).uniform(size=(6, 1))
    assert check_source(_Base(), x).ok  # the correct base passes everything
    result = check_source(cls(), x, raise_on_failure=False)
    assert isinstance(result, CheckResult)
    assert check in result.failed, result
    with pytest.raises(AssertionError, match=f"FAIL {check}"):
        check_source(cls(), x)


@pytest.mark.parametrize("cls, check", [
    (Mutates, "input_not_modified"), (IgnoresMask, "mask_gives_vacuous"), (WrongShape, "valid_mass"),
    (RenamesParam, "clone_params"), (LeadBlind, "lead_batch"), (StreamsDifferently, "streaming_equals_batch"),
])
def test_each_check_alone_finds_what_check_source_finds(cls, check):
    """source_checks: one check run by itself, before any other (here last-to-first), gives check_source's outcome."""
    x = np.random.default_rng(0).uniform(size=(6, 1))
    whole = check_source(cls(), x, raise_on_failure=False)
    pairs = source_checks(cls(), x)
    assert [name for name, _ in pairs] == list(CHECKS) == [c.name for c in whole.checks]
    alone = {name: run() for name, run in reversed(pairs)}
    assert tuple(alone[name] for name in CHECKS) == whole.checks
    assert dict(source_checks(cls(), x))[check]().status == "failed"


def test_a_check_raises_for_its_status():
    x = np.random.default_rng(0).uniform(size=(6, 1))
    checks = dict(source_checks(IgnoresMask(), x))
    assert checks["repr"]().raise_for_status().status == "passed"
    with pytest.raises(AssertionError, match="'mask_gives_vacuous' failed: evaluate"):
        checks["mask_gives_vacuous"]().raise_for_status()
    with pytest.raises(unittest.SkipTest, match="'equal_seeds' skipped: the source is not stochastic"):
        checks["equal_seeds"]().raise_for_status()


class Noisy(_Base):
    stochastic = True

    def __init__(self, name: str = "noisy", frame: ev.Frame = F, seed: int | None = None) -> None:
        super().__init__(name, frame)
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def _vals(self, x):
        return bayes(np.clip(x + 0.01 * self._rng.normal(size=x.shape), 0, 1))

    def step(self, x_t, *, dropped=False, state=None):
        raise NotImplementedError


class NoisyIgnoresSeed(Noisy):
    def __init__(self, name: str = "noisy", frame: ev.Frame = F, seed: int | None = None) -> None:
        super().__init__(name, frame, seed)
        self._rng = np.random.default_rng()


def test_seed_check_for_stochastic_sources():
    x = np.random.default_rng(0).uniform(0.1, 0.9, size=(6, 1))
    Noisy.streaming = False
    NoisyIgnoresSeed.streaming = False
    good = check_source(Noisy(seed=1), x, raise_on_failure=False)
    assert good["equal_seeds"].status == "passed"
    assert good.skipped["streaming_equals_batch"] == "the source is not streaming (streaming = False)"
    assert "equal_seeds" in check_source(NoisyIgnoresSeed(seed=1), x, raise_on_failure=False).failed


class Learner(_Base):
    learned = True

    def __init__(self, name: str = "learner", frame: ev.Frame = F) -> None:
        super().__init__(name, frame)
        self.bias_ = None

    def fit(self, x, y, **kw):
        self.bias_ = float(np.mean(y))
        return self

    def evaluate(self, x, *, mask=None, state=None):
        if self.bias_ is None:
            raise NotFittedError("Learner is not fitted")
        return super().evaluate(x, mask=mask)


def test_clone_of_learned_source_must_be_unfitted():
    x = np.random.default_rng(0).uniform(size=(6, 1))
    res = check_source(Learner().fit(x, np.ones(6)), x)
    assert res["clone_unfitted"].status == "passed"

    class RemembersFit(Learner):
        def clone(self):
            return pickle.loads(pickle.dumps(self))

    assert "clone_unfitted" in check_source(RemembersFit().fit(x, np.ones(6)), x, raise_on_failure=False).failed


def test_check_result_repr_lists_every_check():
    src, kw = ConstantSource.conformance_example()
    text = repr(check_source(src, **kw))
    assert text.splitlines()[0].startswith("CheckResult(ConstantSource(name='constant'")
    assert "  SKIP input_not_modified: the source takes no input (example_input is None)" in text
    assert "  PASS streaming_equals_batch" in text


@pytest.mark.parametrize("shape, mask_shape", [((5,), (5,)), ((2, 6), (2, 6)), ((2, 6), (6,)), ((3, 4), (3, 1)), ((), ())])
def test_vacate_is_mask_values_in_place(shape, mask_shape):
    from evidence.sources import mask_values, vacate
    rng = np.random.default_rng(0)
    values = rng.dirichlet(np.ones(4), size=shape)
    mask = rng.random(mask_shape) < 0.5
    want = mask_values(values, mask)
    assert want is values or not np.shares_memory(want, values)       # mask_values never writes its input
    mine = values.copy()
    got = vacate(mine, mask)
    assert got is mine
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got[np.broadcast_to(mask, shape)], np.tile([0.0, 0.0, 0.0, 1.0], (int(np.broadcast_to(mask, shape).sum()), 1)))
    assert vacate(values, None) is values and vacate(values, np.zeros(mask_shape, bool)) is values


def test_as_mask_names_the_argument_it_checks():
    from evidence.sources import as_mask

    assert as_mask(None, (2,), "S") is None
    assert as_mask(False, (2,), "S.step", param="dropped").tolist() == [False, False]
    with pytest.raises(ValueError, match=r"'dropped' argument of S\.step must be a bool array"):
        as_mask([1, 0], (2,), "S.step", param="dropped")
    with pytest.raises(ValueError, match=r"'mask' argument of S must broadcast to the batch "
                                         r"shape \(2,\)\. Got shape \(3,\)"):
        as_mask(np.zeros(3, bool), (2,), "S")
