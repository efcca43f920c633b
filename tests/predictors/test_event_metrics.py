"""Event metrics on whole recordings (predictors.evaluation.event_metrics): hand-worked
examples, a loop-by-loop reference, hypothesis properties, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from predictors.evaluation import (EVENT_METRICS, EvaluationError, event_metrics,
                                   match_events)


def _same(a, b):
    """Equal metric dicts, NaN equal to NaN, floats to 1e-12."""
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k], dtype=float), np.asarray(b[k], dtype=float)
        assert np.allclose(x, y, rtol=0, atol=1e-12, equal_nan=True), (k, x, y)


# -- hand-worked ----------------------------------------------------------------------------

def test_a_hand_worked_example():
    # recording 0: 20 frames, events [2, 6) label 1 and [10, 18) label 2
    # recording 1: 10 frames, event [0, 5) label 1; recording 2: 8 frames, no event
    events = ([0, 0, 1], [2, 10, 0], [6, 18, 5], [1, 2, 1])
    triggers = ([0, 0, 0, 0, 0, 1, 2, 2],
                [3, 5, 8, 17, 13, 9, 0, 7],
                [1, 1, 2, 1, 2, 1, 1, 1])
    m = event_metrics(triggers, events, lengths=[20, 10, 8], frame_rate=4.0)
    # frame 3 detects event 0 (2 of 4 frames seen), frame 5 repeats, 8 is a false alarm,
    # 13 detects event 1 (4 of 8 seen, label 2: right), 17 repeats; recording 1: 9 is a
    # false alarm, its event is missed; recording 2: two false alarms
    assert m.match.trigger_kind.tolist() == [1, 2, 0, 2, 1, 0, 0, 0]
    assert m.match.trigger_event.tolist() == [0, 0, -1, 1, 1, -1, -1, -1]
    assert m.match.event_trigger.tolist() == [0, 4, -1]
    p = m.pooled
    assert (p["n_events"], p["n_triggers"], p["detected"], p["missed"], p["false_alarms"],
            p["repeats"]) == (3, 8, 2, 1, 4, 2)
    assert p["precision"] == pytest.approx(2 / 6) and p["recall"] == pytest.approx(2 / 3)
    assert p["f1"] == pytest.approx(2 * 2 / (2 * 2 + 4 + 1))
    assert p["repeat_fraction"] == pytest.approx(2 / 8)
    # background: (20 - 12) + (10 - 5) + 8 = 21 frames = 5.25 s
    assert p["background_minutes"] == pytest.approx(5.25 / 60)
    assert p["false_alarms_per_minute"] == pytest.approx(4 / (5.25 / 60))
    assert p["latency_fraction"] == pytest.approx(0.5)            # median of 2/4 and 4/8
    assert p["latency_seconds"] == pytest.approx((2 / 4 + 4 / 4) / 2)   # 0.5 s and 1.0 s
    assert p["label_accuracy"] == 1.0
    per = m.per_recording
    assert per["detected"].tolist() == [2, 0, 0] and per["false_alarms"].tolist() == [1, 1, 2]
    assert per["recall"][:2].tolist() == [1.0, 0.0] and math.isnan(per["recall"][2])
    assert per["precision"].tolist()[:2] == [2 / 3, 0.0] and per["precision"][2] == 0.0
    assert per["latency_seconds"][0] == pytest.approx(0.75) and math.isnan(per["latency_seconds"][1])
    assert per["f1"][2] == 0.0                                    # no events, false alarms


def test_the_first_trigger_decides_the_label_and_ties_take_the_smallest_label():
    events = ([0], [0], [10], [2])
    m = event_metrics(([0, 0], [4, 1], [2, 1]), events, [10], 1.0)
    assert m.match.event_trigger.tolist() == [1] and m.pooled["label_accuracy"] == 0.0
    assert m.pooled["latency_fraction"] == pytest.approx(0.2)
    m = event_metrics(([0, 0], [3, 3], [2, 1]), events, [10], 1.0)
    assert m.match.event_trigger.tolist() == [1] and m.match.trigger_kind.tolist() == [2, 1]


def test_a_trigger_at_the_last_frame_sees_the_whole_event_and_at_offset_is_outside():
    events = ([0], [2], [6], [1])
    m = event_metrics(([0], [5], [1]), events, [8], 2.0)
    assert m.pooled["latency_fraction"] == 1.0 and m.pooled["latency_seconds"] == 2.0
    m = event_metrics(([0], [6], [1]), events, [8], 2.0)
    assert m.pooled["false_alarms"] == 1 and m.pooled["detected"] == 0
    assert math.isnan(m.pooled["latency_fraction"]) and math.isnan(m.pooled["label_accuracy"])


def test_no_triggers_and_no_events():
    m = event_metrics(([], [], []), ([0], [0], [3], [1]), [5], 10.0)
    assert m.pooled["recall"] == 0.0 and math.isnan(m.pooled["precision"])
    assert m.pooled["f1"] == 0.0 and m.pooled["false_alarms_per_minute"] == 0.0
    m = event_metrics(([], [], []), ([], [], [], []), [5], 10.0)
    assert math.isnan(m.pooled["f1"]) and m.pooled["n_events"] == 0
    m = event_metrics(([], [], []), ([0], [0], [5], [1]), [5], 10.0)   # no background at all
    assert math.isnan(m.pooled["false_alarms_per_minute"])


def test_dicts_and_json(tmp_path):
    m = event_metrics({"recording": [0], "frame": [1], "label": [1]},
                      {"recording": [0], "onset": [0], "offset": [2], "label": [1]}, [4], 2.0)
    d = m.to_dict(["rec-a"])
    assert list(d["pooled"]) == list(EVENT_METRICS)
    assert d["per_recording"][0]["recording"] == "rec-a"
    assert d["pooled"]["detected"] == 1 and isinstance(d["pooled"]["detected"], int)
    import json
    json.dumps(d, allow_nan=False)                      # NaN is written as null
    m = event_metrics(([], [], []), ([], [], [], []), [4], 2.0)
    assert m.to_dict()["pooled"]["precision"] is None
    with pytest.raises(EvaluationError, match="must name 1 recordings"):
        m.to_dict(["a", "b"])


@pytest.mark.parametrize("triggers, events, lengths, rate, match", [
    (([0], [5], [1]), ([0], [0], [2], [1]), [5], 1.0, r"trigger 0 .* outside its recording 0: "
                                                      r"frame 5, .* frames 0 \.\. 4"),
    (([1], [0], [1]), ([], [], [], []), [5], 1.0, r"triggers\.recording .* 0 \.\. 0; got 1"),
    (([], [], []), ([0], [2], [6], [1]), [5], 1.0, r"event 0 .* 0 <= onset < offset <= .* got "
                                                   r"\[2, 6\)"),
    (([], [], []), ([0], [3], [3], [1]), [5], 1.0, r"event 0"),
    (([], [], []), ([0, 0], [0, 2], [3, 4], [1, 1]), [5], 1.0, r"events 0 and 1 .* overlap"),
    (([0], [1]), ([], [], [], []), [5], 1.0, r"3 parallel arrays \(recording, frame, label\); "
                                             r"got 2"),
    (([0], [1, 2], [1]), ([], [], [], []), [5], 1.0, r"must have one length; got \[1, 2, 1\]"),
    (([0], [1.5], [1]), ([], [], [], []), [5], 1.0, r"triggers\.frame .* integers"),
    ({"recording": [0]}, ([], [], [], []), [5], 1.0, r"missing \['frame', 'label'\]"),
    (([], [], []), ([], [], [], []), [0], 1.0, r"lengths.* >= 1"),
    (([], [], []), ([], [], [], []), [5], 0.0, r"frame_rate"),
    (([], [], []), ([], [], [], []), [5], float("nan"), r"frame_rate"),
])
def test_bad_input(triggers, events, lengths, rate, match):
    with pytest.raises(EvaluationError, match=match):
        event_metrics(triggers, events, lengths, rate)


# -- a slow reference and properties --------------------------------------------------------

def _reference(triggers, events, lengths, rate):
    """Trigger by trigger, event by event, in plain Python."""
    tr, tf, tl = (list(map(int, c)) for c in triggers)
    er, eo, ef, el = (list(map(int, c)) for c in events)
    first = {}
    kinds = []
    for i in sorted(range(len(tr)), key=lambda i: (tf[i], tl[i])):
        hit = [e for e in range(len(er)) if er[e] == tr[i] and eo[e] <= tf[i] < ef[e]]
        if not hit:
            kinds.append((i, 0))
        elif hit[0] in first:
            kinds.append((i, 2))
        else:
            first[hit[0]] = i
            kinds.append((i, 1))
    kind = dict(kinds)
    d = len(first)
    fa = sum(1 for k in kind.values() if k == 0)
    rep = sum(1 for k in kind.values() if k == 2)
    background = sum(lengths) - sum(f - o for o, f in zip(eo, ef))
    lat = [(tf[first[e]] - eo[e] + 1) / (ef[e] - eo[e]) for e in sorted(first)]
    sec = [(tf[first[e]] - eo[e] + 1) / rate for e in sorted(first)]
    nan = float("nan")
    return {
        "detected": d, "false_alarms": fa, "repeats": rep, "missed": len(er) - d,
        "precision": d / (d + fa) if d + fa else nan, "recall": d / len(er) if er else nan,
        "f1": 2 * d / (2 * d + fa + len(er) - d) if (d + fa + len(er)) else nan,
        "false_alarms_per_minute": fa / (background / rate / 60) if background else nan,
        "latency_fraction": float(np.median(lat)) if lat else nan,
        "latency_seconds": float(np.median(sec)) if sec else nan,
        "label_accuracy": (sum(tl[first[e]] == el[e] for e in first) / d) if d else nan,
    }


@st.composite
def scenes(draw, max_recordings=4):
    """Recordings with non-overlapping events and triggers anywhere in them."""
    R = draw(st.integers(1, max_recordings))
    lengths = draw(st.lists(st.integers(1, 40), min_size=R, max_size=R))
    er, eo, ef, el = [], [], [], []
    for r, T in enumerate(lengths):
        cuts = sorted(draw(st.sets(st.integers(0, T), max_size=8)))
        for a, b in zip(cuts[::2], cuts[1::2]):
            if b > a:
                er.append(r), eo.append(a), ef.append(b), el.append(draw(st.integers(1, 3)))
    n = draw(st.integers(0, 12))
    tr = draw(st.lists(st.integers(0, R - 1), min_size=n, max_size=n))
    tf = [draw(st.integers(0, lengths[r] - 1)) for r in tr]
    tl = draw(st.lists(st.integers(0, 3), min_size=n, max_size=n))
    rate = draw(st.sampled_from([1.0, 10.0, 25.0]))
    return (tr, tf, tl), (er, eo, ef, el), lengths, rate


@given(scenes())
def test_equals_the_reference(scene):
    triggers, events, lengths, rate = scene
    m = event_metrics(triggers, events, lengths, rate).pooled
    ref = _reference(triggers, events, lengths, rate)
    _same({k: m[k] for k in ref}, ref)


@given(scenes())
def test_counts_add_up_and_ratios_lie_in_range(scene):
    triggers, events, lengths, rate = scene
    m = event_metrics(triggers, events, lengths, rate)
    p, per = m.pooled, m.per_recording
    assert p["detected"] + p["missed"] == p["n_events"] == len(events[0])
    assert p["detected"] + p["false_alarms"] + p["repeats"] == p["n_triggers"]
    for k in ("n_events", "n_triggers", "detected", "missed", "false_alarms", "repeats"):
        assert int(per[k].sum()) == p[k]
    assert per["background_minutes"].sum() == pytest.approx(p["background_minutes"])
    for k in ("precision", "recall", "f1", "repeat_fraction", "label_accuracy",
              "latency_fraction"):
        v = np.asarray([p[k], *per[k]])
        v = v[~np.isnan(v)]
        assert ((v >= 0) & (v <= 1)).all(), k
    lat = m.match.latency_fraction
    assert ((lat[~np.isnan(lat)] > 0) & (lat[~np.isnan(lat)] <= 1)).all()
    for r in range(len(lengths)):   # the vectorised per-recording medians
        mine = (np.asarray(events[0], dtype=int) == r) & (m.match.event_trigger >= 0)
        want = np.median(lat[mine]) if mine.any() else np.nan
        assert np.allclose(per["latency_fraction"][r], want, equal_nan=True)


@given(scenes(), st.randoms(use_true_random=False))
def test_permuting_the_triggers_changes_nothing(scene, rnd):
    (tr, tf, tl), events, lengths, rate = scene
    order = list(range(len(tr)))
    rnd.shuffle(order)
    a = event_metrics((tr, tf, tl), events, lengths, rate)
    b = event_metrics(([tr[i] for i in order], [tf[i] for i in order], [tl[i] for i in order]),
                      events, lengths, rate)
    _same(a.pooled, b.pooled)
    _same(a.per_recording, b.per_recording)
    # trigger by trigger too (of two identical triggers, either may be the repeat)
    assert sorted(zip(tr, tf, tl, a.match.trigger_kind.tolist())) == \
        sorted(zip(*(np.asarray(c)[order].tolist() for c in (tr, tf, tl)),
                   b.match.trigger_kind.tolist()))


@given(scenes(), st.data())
def test_a_trigger_outside_every_event_adds_one_false_alarm(scene, data):
    (tr, tf, tl), events, lengths, rate = scene
    er, eo, ef, _ = events
    free = [(r, f) for r in range(len(lengths)) for f in range(lengths[r])
            if not any(er[e] == r and eo[e] <= f < ef[e] for e in range(len(er)))]
    if not free:
        return
    r, f = data.draw(st.sampled_from(free))
    a = event_metrics((tr, tf, tl), events, lengths, rate)
    b = event_metrics((tr + [r], tf + [f], tl + [1]), events, lengths, rate)
    assert b.pooled["false_alarms"] == a.pooled["false_alarms"] + 1
    assert b.per_recording["false_alarms"][r] == a.per_recording["false_alarms"][r] + 1
    for k in ("detected", "repeats", "latency_fraction", "latency_seconds", "label_accuracy",
              "recall"):
        _same({k: a.pooled[k]}, {k: b.pooled[k]})


@given(scenes(), st.data())
def test_a_later_trigger_in_a_detected_event_is_a_repeat(scene, data):
    triggers, events, lengths, rate = scene
    a = event_metrics(triggers, events, lengths, rate)
    detected = np.flatnonzero(a.match.event_trigger >= 0)
    if not detected.size:
        return
    e = int(data.draw(st.sampled_from(detected.tolist())))
    first = int(triggers[1][a.match.event_trigger[e]])
    f = data.draw(st.integers(first, events[2][e] - 1))
    b = event_metrics((triggers[0] + [events[0][e]], triggers[1] + [f], triggers[2] + [99]),
                      events, lengths, rate)
    assert b.pooled["repeats"] == a.pooled["repeats"] + 1
    for k in ("detected", "false_alarms", "latency_fraction", "label_accuracy"):
        _same({k: a.pooled[k]}, {k: b.pooled[k]})


@given(scenes())
def test_a_trigger_at_every_onset_detects_everything_after_one_frame(scene):
    _, events, lengths, rate = scene
    er, eo, ef, el = events
    m = event_metrics((er, eo, el), events, lengths, rate)
    if not er:
        assert math.isnan(m.pooled["recall"])
        return
    frac = 1 / (np.asarray(ef) - np.asarray(eo))
    assert m.pooled["recall"] == 1.0 and m.pooled["precision"] == 1.0 and m.pooled["f1"] == 1.0
    assert m.pooled["false_alarms"] == 0 and m.pooled["repeats"] == 0
    assert np.allclose(m.match.latency_fraction, frac)
    assert m.pooled["latency_fraction"] == pytest.approx(np.median(frac))
    assert m.pooled["latency_seconds"] == pytest.approx(1 / rate)
    assert m.pooled["label_accuracy"] == 1.0


def test_match_events_alone():
    m = match_events(([0, 0], [0, 1], [1, 1]), ([0], [1], [3], [1]), [4])
    assert m.trigger_kind.tolist() == [0, 1] and m.latency_frames.tolist() == [1.0]
    assert m.label_correct.tolist() == [True]


def test_a_large_input_in_one_pass():
    rng = np.random.default_rng(0)
    R, T = 50, 20_000
    er = np.repeat(np.arange(R), 30)
    eo = np.tile(np.arange(30) * 600, R) + 100
    ef = eo + rng.integers(40, 250, er.size)
    n = 50_000
    tr, tf = rng.integers(0, R, n), rng.integers(0, T, n)
    m = event_metrics((tr, tf, np.ones(n, int)), (er, eo, ef, np.ones(er.size, int)),
                      np.full(R, T), 25.0)
    inside = ((tf[:, None] >= eo[None]) & (tf[:, None] < ef[None]) & (tr[:, None] == er[None]))
    assert m.pooled["false_alarms"] == int((~inside.any(axis=1)).sum())
    assert m.pooled["detected"] == int(inside.any(axis=0).sum())
