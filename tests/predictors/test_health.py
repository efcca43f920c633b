"""predictors.health.SensorHealth: the per-sensor fault evidence."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predictors.health import HealthError, SensorHealth, sidak

SENSORS = ["a", "a", "a", "b", "b"]

# The exact comparisons of p-values below (batch rows alone, truncated, streamed, a masked gap)
# are exact by construction: the recursion is elementwise and runs frame by frame through the
# same _Detector.update in every route, the statistics are elementwise plus np.einsum without
# optimize (numpy's own loop, no BLAS, summing over the channels in the same order whatever the
# batch shape), and a p-value is a rank among the reference statistics, (count + 1) / (n + 1).


def walks(n: int, l_max: int = 30, seed: int = 0, c: int = 5) -> np.ndarray:
    """Healthy data: per-channel random walks with per-segment offsets and noise."""
    rng = np.random.default_rng(seed)
    x = 0.3 * rng.standard_normal((n, l_max, c)).cumsum(axis=1)
    x += rng.standard_normal((n, 1, c)) + np.arange(c) * 2.0
    return x + 0.1 * rng.standard_normal(x.shape)


@pytest.fixture(scope="module")
def fitted() -> SensorHealth:
    x = walks(64, seed=1)
    return SensorHealth(seed=0).fit(x, SENSORS, groups=np.arange(64) % 8)


def test_detectors_and_validation_groups(fitted):
    assert fitted.detectors_ == ["a", "b", "all"]
    assert len(fitted.validation_groups_) == 2          # a quarter of 8 groups
    one = SensorHealth(joint=False).fit(walks(16), SENSORS, groups=np.arange(16) % 4)
    assert one.detectors_ == ["a", "b"]


@pytest.mark.parametrize("n", [1, 3, 7])
def test_p_values_shape_range_and_batch_independence(fitted, n):
    x = walks(n, seed=5)
    p = fitted.p_values(x)
    assert p.shape == (n, 30, 3)
    assert ((p > 0) & (p <= 1)).all()
    # each segment's p-values do not depend on the others in the batch
    for i in range(n):
        np.testing.assert_array_equal(fitted.p_values(x[i:i + 1])[0], p[i])


def test_clean_p_values_are_valid_on_new_groups(fitted):
    # conformal + Sidak: P(p <= a) <= a on data like the validation groups
    p = SensorHealth.combine(fitted.p_values(walks(200, seed=9)))
    for a in (0.01, 0.05, 0.1, 0.25):
        assert (p <= a).mean() <= a + 0.03


def _fault(x: np.ndarray, kind: str, channels: slice, onset: int) -> np.ndarray:
    y = x.copy()
    rng = np.random.default_rng(3)
    sd = x[:, :, channels].std(axis=1, keepdims=True)
    if kind == "stuck":
        y[:, onset:, channels] = x[:, onset:onset + 1, channels]
    elif kind == "noise":
        y[:, onset:, channels] += 3 * sd * rng.standard_normal(y[:, onset:, channels].shape)
    else:
        y[:, onset:, channels] += 3 * sd
    return y


@pytest.mark.parametrize("kind", ["stuck", "noise", "offset"])
@pytest.mark.parametrize("sensor,channels", [(0, slice(0, 3)), (1, slice(3, 5))])
def test_a_fault_lowers_the_p_value_of_its_sensor(fitted, kind, sensor, channels):
    from earlyturn.diagnostics import auroc

    x = walks(40, seed=11)
    bad = _fault(x, kind, channels, 10)
    pc, pb = fitted.p_values(x), fitted.p_values(bad)
    # the frames after the fault against the same frames without it
    s_bad = -np.log(pb[:, 13:, sensor]).ravel()
    s_clean = -np.log(pc[:, 13:, sensor]).ravel()
    a = auroc(np.r_[s_bad, s_clean], np.r_[np.ones(s_bad.size), np.zeros(s_clean.size)])
    # an offset is only seen against the segment's own past and the training levels,
    # and random walks wander: it is the hardest of the three (0.74 / 0.8 here)
    assert a > {"stuck": 0.9, "noise": 0.9, "offset": 0.7}[kind], (kind, sensor, a)
    # the alarm sees it too; the other sensor's own detector does not
    other = 1 - sensor
    np.testing.assert_array_equal(pb[:, :10], pc[:, :10])           # causal: before onset
    np.testing.assert_array_equal(pb[..., other], pc[..., other])   # untouched sensor
    al_b, al_c = fitted.alarm(bad)[:, 13:], fitted.alarm(x)[:, 13:]
    assert al_b.mean() > al_c.mean() + 0.2


@pytest.mark.parametrize("cut", [1, 2, 9, 30])
def test_causal_truncated_equals_whole(fitted, cut):
    x = walks(6, seed=4)
    whole = fitted.p_values(x)
    part = fitted.p_values(x[:, :cut])
    np.testing.assert_array_equal(part, whole[:, :cut])


@pytest.mark.parametrize("n", [1, 4])
def test_streaming_equals_batch_with_masks_and_gaps(fitted, n):
    x = walks(n, seed=6)
    x[:, 5, 1] = np.nan                           # a non-finite value: sensor a gives no evidence
    mask = np.zeros((n, 30), dtype=bool)
    mask[:, 12:15] = True                         # dropped frames
    lengths = np.full(n, 30)
    lengths[0] = 20                               # padding after frame 20
    batch = fitted.p_values(x, lengths, mask)
    assert (batch[:, 5, 0] == 1).all() and (batch[:, 5, 2] == 1).all()
    assert (batch[:, 12:15] == 1).all() and (batch[0, 20:] == 1).all()
    fitted.reset(n)
    pad = np.arange(30)[None, :] >= lengths[:, None]
    for t in range(30):
        np.testing.assert_array_equal(fitted.step(x[:, t], mask[:, t] | pad[:, t]), batch[:, t])


def test_masked_frames_leave_the_state_as_it_was(fitted):
    # dropping frames 10..14 gives, after them, the p-values of the data with those frames cut
    x = walks(3, seed=8)
    mask = np.zeros((3, 30), dtype=bool)
    mask[:, 10:15] = True
    with_gap = fitted.p_values(x, mask=mask)
    cut = fitted.p_values(np.concatenate([x[:, :10], x[:, 15:]], axis=1))
    # exact by construction (see the top): a masked frame leaves the state bit for bit as it was
    np.testing.assert_allclose(with_gap[:, 15:], cut[:, 10:], rtol=0, atol=0)


def test_masses_are_simple_support_functions(fitted):
    from evidence import Mass

    x = walks(2, seed=2)
    m = fitted.masses(x)
    p = fitted.p_values(x)
    assert isinstance(m, Mass) and m.batch_shape == (2, 30, 3)
    np.testing.assert_allclose(m.belief("faulty"), 1 - p, atol=1e-15)
    np.testing.assert_allclose(m.plausibility("ok"), p, atol=1e-15)
    np.testing.assert_array_equal(m.belief("ok"), 0.0)


def test_round_trip_through_a_file(fitted, tmp_path):
    path = tmp_path / "health.json"
    fitted.save(path)
    back = SensorHealth.load(path)
    x = walks(3, seed=7)
    np.testing.assert_array_equal(back.p_values(x), fitted.p_values(x))
    assert back.detectors_ == fitted.detectors_


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.update(format="other"), "not a sensor-health file"),
    (lambda d: d.pop("fitted"), "malformed"),
    (lambda d: d["fitted"][0].update(channels=[0, 99]), "malformed"),
    (lambda d: d["fitted"][0].update(reference=[[1.0, 2.0]]), "malformed"),
    (lambda d: d.update(detectors=["a"]), "fitted detectors"),
])
def test_bad_files_name_the_file(fitted, tmp_path, edit, match):
    doc = fitted.to_dict()
    edit(doc)
    path = tmp_path / "h.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(HealthError, match=match) as err:
        SensorHealth.load(path)
    assert str(path) in str(err.value)
    path.write_text("{not json")
    with pytest.raises(HealthError, match="cannot be read"):
        SensorHealth.load(path)


@pytest.mark.parametrize("kwargs,match", [
    ({"X": np.zeros((4, 5))}, "sensors must name each of the 5"),
    ({"X": np.zeros((4, 6, 5)), "groups": np.zeros(4)}, "at least 2 groups"),
    ({"X": np.zeros((4, 6, 5)), "groups": np.arange(3)}, "one entry per segment"),
    ({"X": np.zeros((4, 6, 5)), "lengths": np.array([1, 2, 9, 3])}, "lengths must be 4"),
    ({"X": np.zeros((4, 6, 5)), "mask": np.zeros((4, 5), bool)}, "mask must be a boolean"),
    ({"X": np.zeros((4, 6, 5)), "validation_groups": [0, 1, 2, 3]}, "some, not all"),
    ({"X": "abc"}, "numeric array"),
])
def test_fit_errors(kwargs, match):
    kw = {"sensors": SENSORS, "groups": np.arange(4)} | kwargs
    if kwargs.get("X") is not None and np.ndim(kwargs["X"]) == 2:
        kw["sensors"] = SENSORS[:4]
    with pytest.raises(HealthError, match=match):
        SensorHealth().fit(**kw)


def test_use_errors(fitted):
    from evidence import NotFittedError

    with pytest.raises(NotFittedError):
        SensorHealth().p_values(np.zeros((1, 3, 5)))
    with pytest.raises(HealthError, match="fitted on 5 channels; X has 4"):
        fitted.p_values(np.zeros((1, 3, 4)))
    fitted.reset(2)
    with pytest.raises(HealthError, match=r"expected a frame of shape \(2, 5\)"):
        fitted.step(np.zeros(5))
    with pytest.raises(HealthError, match="validation_fraction"):
        SensorHealth(validation_fraction=1.0)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 3), l_max=st.integers(1, 12), scale=st.floats(1e-3, 1e3),
       seed=st.integers(0, 2**16))
def test_any_finite_input_gives_p_values_in_range(fitted, n, l_max, scale, seed):
    x = scale * np.random.default_rng(seed).standard_normal((n, l_max, 5))
    p = fitted.p_values(x)
    n_ref = min(len(d.reference) for d in fitted._dets)
    assert p.shape == (n, l_max, 3)
    assert (p >= 1.0 / (n_ref + 1) - 1e-15).all() and (p <= 1).all()


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=6))
def test_sidak_lies_between_the_minimum_and_bonferroni(ps):
    p = np.array(ps)
    s = float(sidak(p))
    m, d = p.min(), len(p)
    assert m - 1e-15 <= s <= min(1.0, d * m) + 1e-15
    np.testing.assert_allclose(s, 1.0 - (1.0 - m) ** d, atol=1e-15)


def test_sidak_ranks_frames_that_bonferroni_ties():
    p = np.array([[0.3, 0.9, 0.5, 0.8], [0.5, 0.6, 0.7, 0.9], [1.0, 1.0, 1.0, 1.0]])
    s = sidak(p)
    assert s[0] < s[1] < s[2] == 1.0               # Bonferroni gives 1, 1, 1
    np.testing.assert_allclose(sidak(np.array([[1e-12, 0.5, 0.5]])), [3e-12], rtol=1e-9)


def test_alarm_ranks_clean_frames(fitted):
    # no block of ties at alarm 0: the frames of healthy data are ranked too
    a = fitted.alarm(walks(50, seed=9))
    assert (a == 0).mean() < 0.01
    assert len(np.unique(a)) > 100
