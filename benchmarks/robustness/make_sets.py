"""Write the robustness set: one segments ``.npz`` per set, and ``sets.json`` describing them.

The project is judged on segments files it has never seen (other sensors,
channel counts, subjects, real data). This script builds the files we judge
ourselves on, beside the default simulated dataset: public **real** data
converted by us (from the small datasets the aeon wheel ships) and
**simulated** variants (the project's own simulator with other seeds and
parameters, post-hoc transformations of its segments, and an independent
generator, ``turn_taking.py``). ``README.md`` beside this file says what each
set is, how it was made and what it cannot tell.

Run::

    .venv/bin/python benchmarks/robustness/make_sets.py            # all sets, cached
    .venv/bin/python benchmarks/robustness/make_sets.py --sets basicmotions,turn_taking
    .venv/bin/python benchmarks/robustness/make_sets.py --list

Files go to ``--out`` (default ``$EARLYTURN_CACHE/robustness`` or
``~/.cache/earlyturn/robustness``): ``<name>.npz`` per set and ``sets.json``.
A set whose file exists and whose recipe (every number that makes it, and the
versions of the simulator and of aeon) has not changed is not rebuilt
(``--force`` rebuilds). Every choice below (groupings, seeds, parameters) was
fixed before any method was evaluated on these files; do not tune them to a
result.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:  # siblings (turn_taking) import as plain modules
    sys.path.insert(0, str(_HERE))

import turn_taking  # noqa: E402
from predictors.segments import Segments  # noqa: E402

__all__ = ["SETS", "SKIPPED", "SIM_SIZE", "default_out", "pseudo_subjects",
           "convert_basic_motions", "convert_gunpoint", "simulated_segments",
           "subject_gain_offset", "build_set", "make_sets", "main"]

#: Bump when a recipe's code changes in a way its parameters do not show.
RECIPE_VERSION = 1

#: Subjects x trials of every simulated variant (the default dataset is 12 x 5).
SIM_SIZE = (8, 3)


def default_out() -> Path:
    """``$EARLYTURN_CACHE/robustness``, else ``~/.cache/earlyturn/robustness``."""
    from earlyturn.data.cache import cache_dir

    return cache_dir() / "robustness"


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------
# real data from the aeon wheel
# ---------------------------------------------------------------------------------------

def _aeon_version() -> str:
    from importlib.metadata import version

    return version("aeon")


def _aeon(loader: str, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
    import aeon.datasets as ad

    with warnings.catch_warnings():  # aeon's own deprecation notices are not ours to act on
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        return getattr(ad, loader)(**kwargs)


def pseudo_subjects(labels: Sequence[Any], groups: int, seed: int, prefix: str = "p"
                    ) -> np.ndarray:
    """Random groups of (nearly) equal size, stratified by ``labels``.

    Each label's items are shuffled (``default_rng(seed)``) and dealt round
    robin over the groups, the dealing of one label starting where the
    previous label's stopped, so group sizes differ by at most one and every
    group holds every label as evenly as the counts allow.

    Returns
    -------
    ndarray of str
        ``'p01'``, ``'p02'``, ... per item.
    """
    lab = np.asarray(labels)
    rng = np.random.default_rng(seed)
    group = np.empty(lab.shape[0], dtype=np.int64)
    start = 0
    for value in np.unique(lab):
        idx = rng.permutation(np.flatnonzero(lab == value))
        group[idx] = (start + np.arange(idx.size)) % groups
        start = (start + idx.size) % groups
    return np.array([f"{prefix}{g + 1:02d}" for g in group])


def _from_series(X: np.ndarray, y: np.ndarray, subject: np.ndarray, instrument: np.ndarray,
                 channels: list[str], sensors: list[str], frame_rate: float) -> Segments:
    # aeon's numpy3d is (n_cases, n_channels, n_timepoints); ours is (N, L, C)
    Xs = np.transpose(np.asarray(X, dtype=np.float64), (0, 2, 1)).astype(np.float32)
    lengths = np.full(Xs.shape[0], Xs.shape[1], dtype=np.int64)
    return Segments(X=Xs, lengths=lengths, y=y.astype(np.int64), subject=subject,
                    trial=np.ones(Xs.shape[0], dtype=np.int64), instrument=instrument,
                    channels=channels, sensors=sensors, frame_rate=frame_rate)


#: BasicMotions: the grouping fixed before any result was looked at.
BASIC_MOTIONS_POSITIVE = ("running", "badminton")


def convert_basic_motions(groups: int = 8, seed: int = 0) -> tuple[Segments, dict]:
    """BasicMotions (UEA) as a binary segments file.

    80 series (TRAIN and TEST merged) of 6 channels (accelerometer x/y/z, then
    gyroscope x/y/z, the order of the UEA description) at 10 Hz, 100 frames.
    y = 1 for the vigorous activities (running, badminton), 0 for standing and
    walking. Pseudo-subjects: ``groups`` random groups stratified by activity.
    """
    X, y = _aeon("load_basic_motions")
    y = np.asarray(y).astype(str)
    yb = np.isin(y, BASIC_MOTIONS_POSITIVE).astype(np.int64)
    subject = pseudo_subjects(y, groups, seed)
    instrument = np.where(yb == 1, y, "")
    channels = ["acc.x", "acc.y", "acc.z", "gyro.x", "gyro.y", "gyro.z"]
    sensors = ["acc"] * 3 + ["gyro"] * 3
    seg = _from_series(X, yb, subject, instrument, channels, sensors, 10.0)
    per_group = {g: {a: int(((subject == g) & (y == a)).sum()) for a in np.unique(y)}
                 for g in np.unique(subject)}
    return seg, {"activities": {a: int((y == a).sum()) for a in np.unique(y)},
                 "activities_per_pseudo_subject": per_group}


def convert_gunpoint(groups: int = 10, seed: int = 0) -> tuple[Segments, dict]:
    """GunPoint (UCR) as a binary segments file: y = 1 Gun-Draw (label '1'), 0 Point ('2').

    200 series (TRAIN and TEST merged), one channel (the x coordinate of the
    right hand's centroid in video), 150 frames; 30 frames/s assumed.
    """
    X, y = _aeon("load_gunpoint")
    y = np.asarray(y).astype(str)
    yb = (y == "1").astype(np.int64)
    subject = pseudo_subjects(y, groups, seed)
    instrument = np.where(yb == 1, "gun_draw", "")
    seg = _from_series(X, yb, subject, instrument, ["video.hand_x"], ["video"], 30.0)
    return seg, {"classes": {"gun_draw": int(yb.sum()), "point": int((1 - yb).sum())}}


# ---------------------------------------------------------------------------------------
# the project's simulator
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SimGroup:
    """One call of :func:`earlyturn.data.simulator.simulate`: who, how many, which parameters."""

    label: str
    subjects: int
    trials: int
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)

    def params(self, base: dict[str, Any]) -> Any:
        from earlyturn.data.simulator import SimulatorParams

        return SimulatorParams(**{**base, **self.overrides})


def _align_path(path: str) -> Any:
    from earlyturn.data.framing import FRAME_RATE, align
    from earlyturn.data.recordings import read_recording

    # exactly what earlyturn.data.segment.segment_dataset does per recording
    return align(read_recording(path, allow_missing=False), rate=FRAME_RATE)


def simulated_segments(work: Path, groups: Sequence[SimGroup], *, base: dict[str, Any] | None = None,
                       jobs: int = 1, progress: bool = True, keep_recordings: bool = False
                       ) -> tuple[Segments, dict]:
    """Simulate each group, align every recording at 20 Hz and cut segments as ``earlyturn segment``.

    Groups are simulated separately (each its own seed and parameters); their
    subjects are renumbered ``sub-01``, ``sub-02``, ... in group order, and all
    recordings are cut together by :func:`earlyturn.data.segment.segment_arrays`
    with its defaults (the paper's operating ratio, the operating length the
    median requesting length over all of them), as ``earlyturn segment`` does.
    The recordings are deleted afterwards unless ``keep_recordings``.
    """
    from earlyturn.data.dataset import open_dataset
    from earlyturn.data.segment import segment_arrays
    from earlyturn.data.simulator import SIMULATOR_VERSION, simulate

    base = dict(base or {})
    work.mkdir(parents=True, exist_ok=True)
    entries, subject_group, made = [], {}, []
    k = 0
    for gi, g in enumerate(groups):
        p = g.params(base)
        path = work / f"g{gi + 1}-{g.label}"
        _say(f"    simulating group {g.label!r}: {g.subjects} subjects x {g.trials} trials, "
             f"seed {g.seed}")
        simulate(path, subjects=g.subjects, trials=g.trials, seed=g.seed, params=p,
                 n_jobs=jobs, progress=progress, overwrite=True)
        made.append(path)
        ds = open_dataset(path)
        rename = {}
        for s in ds.subjects:
            k += 1
            rename[s] = f"sub-{k:02d}"
            subject_group[rename[s]] = {"group": g.label, "simulated_as": s, "seed": g.seed}
        entries += [(rename[e.subject], e.run, str(e.path)) for e in ds]
    _say(f"    aligning {len(entries)} recordings at 20 Hz")
    t0 = time.perf_counter()
    from predictors.parallel import run_folds

    aligned = run_folds(_align_path, [p for _, _, p in entries], n_jobs=jobs, progress=(
        (lambda done, total: _say(f"      {done}/{total} ({time.perf_counter() - t0:.0f} s)"))
        if progress else None))
    arrays = segment_arrays([(s, r, a) for (s, r, _), a in zip(entries, aligned)])
    seg = Segments(**arrays)
    if not keep_recordings:
        for path in made:
            shutil.rmtree(path, ignore_errors=True)
    return seg, {"simulator_version": SIMULATOR_VERSION, "subjects": subject_group,
                 "groups": [dataclasses.asdict(g) for g in groups]}


def subject_gain_offset(seg: Segments, seed: int, gain_sigma: float = 0.5,
                        offset_sd: float = 1.0) -> Segments:
    """Per subject and channel, ``x -> g x + o``: g = exp(N(0, gain_sigma)), o = N(0, offset_sd) * sd.

    ``sd`` is the channel's standard deviation over every valid frame of the
    file (1 where it is 0). Subjects are taken in sorted order and each draws
    all its gains, then all its offsets, from ``default_rng(seed)``. The NaN
    padding stays NaN.
    """
    rng = np.random.default_rng(seed)
    X = np.array(seg.X, dtype=np.float64)
    sd = np.nanstd(X, axis=(0, 1))
    sd = np.where(np.isfinite(sd) & (sd > 0), sd, 1.0)
    for s in sorted(np.unique(seg.subject).tolist()):
        m = seg.subject == s
        g = np.exp(rng.normal(0.0, gain_sigma, seg.n_channels))
        o = rng.normal(0.0, offset_sd, seg.n_channels) * sd
        X[m] = X[m] * g + o
    return Segments(X=X.astype(np.float32), lengths=seg.lengths, y=seg.y, subject=seg.subject,
                    trial=seg.trial, instrument=seg.instrument, channels=seg.channels,
                    sensors=seg.sensors, frame_rate=seg.frame_rate)


# The channels kept by sim_channel_subset (16 of 50), fixed before any evaluation.
CHANNEL_SUBSET = (
    "myo.acceleration_x", "myo.acceleration_y", "myo.acceleration_z",
    "myo.gyroscope_x", "myo.gyroscope_y", "myo.gyroscope_z",
    "epoc.gyro_x", "epoc.gyro_y",
    "kinect.face_pitch", "kinect.face_yaw", "kinect.lean_x", "kinect.lean_y",
    "kinect.right_hand_x", "kinect.right_hand_y", "kinect.right_hand_z", "kinect.audio",
)

# Stronger distractors (sim_distractors): every rate x3, more of the regular ones, larger.
STRONG_DISTRACTORS = {
    "rate_glance": 18.0, "rate_look_up": 4.5, "rate_posture": 3.0, "rate_reach": 3.6,
    "rate_talk": 2.4, "rate_nurse_voice": 1.8, "rate_clatter": 6.0,
    "handback_probability": 1.0, "nurse_echo_probability": 1.0,
    "glance_yaw": 27.0, "glance_pitch": 15.0, "look_up_scale": (0.6, 1.2),
}

# Missing cues (sim_missing_cues): three groups, cues removed by their probabilities.
NO_EARLY_CUES = {"lean_probability": (0.0, 0.0), "head_turner_fraction": 0.0,
                 "looker_gaze_probability": (0.0, 0.0)}
NO_ARM_HAND_CUES = {"arm_probability": (0.0, 0.0), "gesture_probability": (0.0, 0.0)}


# ---------------------------------------------------------------------------------------
# the sets
# ---------------------------------------------------------------------------------------

@dataclass
class Context:
    """Where and how sets are built; ``tiny`` shrinks every simulated set (tests)."""

    out: Path
    tiny: bool = False
    jobs: int = 1
    progress: bool = True
    force: bool = False
    keep_recordings: bool = False
    built: dict[str, Segments] = field(default_factory=dict)
    entries: dict[str, dict] = field(default_factory=dict)

    def sim_size(self) -> tuple[int, int]:
        return (2, 1) if self.tiny else SIM_SIZE

    def sim_base(self) -> dict[str, Any]:
        # tiny: short trials (a few seconds to simulate); full: the simulator's defaults
        return {"trial_min_s": 40.0, "trial_max_s": 60.0} if self.tiny else {}

    def work(self, name: str) -> Path:
        return self.out / "_recordings" / name

    def get(self, name: str) -> Segments:
        """A set this one is derived from (built first when needed)."""
        if name not in self.built:
            build_set(name, self)
        return self.built[name]


@dataclass(frozen=True)
class SetSpec:
    """One set: how to build it, and what to say about it."""

    name: str
    real: bool
    source: str
    label: str
    grouping: str
    made: str
    caveats: tuple[str, ...]
    recipe: Callable[[Context], dict]
    build: Callable[[Context], tuple[Segments, dict]]


def _sim_recipe(groups: Callable[[Context], list[SimGroup]], **extra: Any
                ) -> Callable[[Context], dict]:
    def recipe(ctx: Context) -> dict:
        from earlyturn.data.simulator import SIMULATOR_VERSION, SimulatorParams

        gs = groups(ctx)
        return {"simulator_version": SIMULATOR_VERSION,
                "groups": [dataclasses.asdict(g) | {"parameters_key": g.params(ctx.sim_base()).key()}
                           for g in gs],
                "base": ctx.sim_base(), "default_key": SimulatorParams().key(), **extra}
    return recipe


def _sim_build(groups: Callable[[Context], list[SimGroup]], name: str
               ) -> Callable[[Context], tuple[Segments, dict]]:
    def build(ctx: Context) -> tuple[Segments, dict]:
        return simulated_segments(ctx.work(name), groups(ctx), base=ctx.sim_base(), jobs=ctx.jobs,
                                  progress=ctx.progress, keep_recordings=ctx.keep_recordings)
    return build


def _derived(parent: str, fn: Callable[[Segments], Segments], meta: dict
             ) -> Callable[[Context], tuple[Segments, dict]]:
    def build(ctx: Context) -> tuple[Segments, dict]:
        return fn(ctx.get(parent)), dict(meta, derived_from=parent)
    return build


def _derived_recipe(parent: str, **extra: Any) -> Callable[[Context], dict]:
    def recipe(ctx: Context) -> dict:
        return {"parent": parent, "parent_recipe": SETS[parent].recipe(ctx), **extra}
    return recipe


def _seed1_groups(ctx: Context) -> list[SimGroup]:
    s, t = ctx.sim_size()
    return [SimGroup("default", s, t, 1)]


def _missing_groups(ctx: Context) -> list[SimGroup]:
    if ctx.tiny:
        sizes = (1, 1, 1, 1)
    else:
        sizes = (3, 3, 2, SIM_SIZE[1])
    return [SimGroup("all_cues", sizes[0], sizes[3], 3),
            SimGroup("no_torso_no_gaze", sizes[1], sizes[3], 4, dict(NO_EARLY_CUES)),
            SimGroup("no_arm_no_hand", sizes[2], sizes[3], 5, dict(NO_ARM_HAND_CUES))]


def _distractor_groups(ctx: Context) -> list[SimGroup]:
    s, t = ctx.sim_size()
    return [SimGroup("strong_distractors", s, t, 6, dict(STRONG_DISTRACTORS))]


def _turn_params(ctx: Context) -> turn_taking.TurnTakingParams:
    if ctx.tiny:
        return turn_taking.TurnTakingParams(subjects=3, segments_per_subject=12)
    return turn_taking.TurnTakingParams()


_PSEUDO = ("Pseudo-subjects: the file carries no subject ids, so the 'subjects' are random "
           "groups of series (stratified by class, seed 0). The same real people are in the "
           "training folds of every test group: leave-one-group-out here is not "
           "leave-one-person-out, and it is optimistic about new people.")

_SIM = ("Simulated (earlyturn.data.simulator, at the SIMULATOR_VERSION recorded with this set): "
        "nothing said about real operating rooms follows from it.")

SETS: dict[str, SetSpec] = {}


def _add(spec: SetSpec) -> None:
    SETS[spec.name] = spec


_add(SetSpec(
    name="basicmotions", real=True,
    source="UEA BasicMotions, as shipped in the aeon wheel (aeon.datasets.load_basic_motions)",
    label="1 = running or badminton (vigorous), 0 = standing or walking; fixed before any "
          "result was seen",
    grouping="8 pseudo-subjects of 10 series, stratified by activity (seed 0)",
    made="load_basic_motions() (TRAIN and TEST merged, 80 series x 6 channels x 100 frames), "
         "transposed to (N, L, C); channels acc.x/y/z (sensor acc) and gyro.x/y/z (sensor "
         "gyro); 10 frames/s; no other change (raw values, no normalisation)",
    caveats=(
        _PSEUDO + " The series come from 4 students, each activity recorded 5 times (the "
        "file's header).",
        "Each series is 10 s of one steady activity, not the onset of an event: 'early' "
        "means from the first second of an ongoing activity.",
        "Tiny: 80 segments (40 positive); a fold tests 10 segments, so per-fold F1 is coarse "
        "(read the pooled F1).",
        "The channel order (accelerometer, then gyroscope) is the UEA description's; units "
        "are not stated in the file. trial is 1 for every series (no recording index).",
        "Another binary grouping (e.g. moving vs standing) would be another task; only this "
        "one is reported.",
    ),
    recipe=lambda ctx: {"aeon": _aeon_version(), "loader": "load_basic_motions", "groups": 8,
                        "seed": 0, "positive": list(BASIC_MOTIONS_POSITIVE)},
    build=lambda ctx: convert_basic_motions(8, 0),
))

_add(SetSpec(
    name="gunpoint", real=True,
    source="UCR GunPoint, as shipped in the aeon wheel (aeon.datasets.load_gunpoint)",
    label="1 = Gun-Draw (class '1'), 0 = Point (class '2'); the archive's own two classes",
    grouping="10 pseudo-subjects of 20 series, stratified by class (seed 0)",
    made="load_gunpoint() (TRAIN and TEST merged, 200 series x 1 channel x 150 frames); channel "
         "video.hand_x (sensor video); 30 frames/s assumed; no other change",
    caveats=(
        _PSEUDO + " In reality there are only two actors (one female, one male).",
        "The archive z-normalised every series over its whole length: a prefix carries the "
        "mean and sd of the full series, information from the future that a live system "
        "would not have. Early results on it are optimistic for that reason.",
        "The frame rate is not stated in the file; 30 frames/s (video) is assumed. It only "
        "scales times in reports.",
        "One sensor with one channel: fusion configurations have a single source, and "
        "channel selection has nothing to choose.",
    ),
    recipe=lambda ctx: {"aeon": _aeon_version(), "loader": "load_gunpoint", "groups": 10,
                        "seed": 0, "positive": "1"},
    build=lambda ctx: convert_gunpoint(10, 0),
))

_add(SetSpec(
    name="sim_seed1", real=False,
    source="earlyturn.data.simulator, default parameters, seed 1",
    label="1 = requesting, 0 = operating (as the default dataset)",
    grouping="8 simulated subjects",
    made="simulate(subjects=8, trials=3, seed=1) with SimulatorParams() (the default "
         "dataset is 12 x 5, seed 0), then aligned at 20 Hz and cut as `earlyturn segment` "
         "(the paper's operating ratio 1305/846)",
    caveats=(
        _SIM,
        "Same model and parameters as the default dataset: it tests sensitivity to the seed "
        "and to a smaller training set (7 subjects x 3 trials a fold), not the simulator's "
        "assumptions.",
    ),
    recipe=_sim_recipe(_seed1_groups),
    build=_sim_build(_seed1_groups, "sim_seed1"),
))

_add(SetSpec(
    name="sim_gain_offset", real=False,
    source="sim_seed1, transformed",
    label="as sim_seed1",
    grouping="as sim_seed1",
    made="sim_seed1's segments with, per subject and channel, x -> g*x + o, "
         "g = exp(N(0, 0.5)), o = N(0, 1) x the channel's sd over the file (seed 11; "
         "subject_gain_offset in make_sets.py)",
    caveats=(
        _SIM,
        "A post-hoc transformation of the segments (the simulator has no parameter for "
        "sensor gain or offset): it is linear, constant over a subject's trials, and applied "
        "after alignment, so it changes no dropout, clipping (EMG int8) or timing.",
        "Paired with sim_seed1 (the same segments): a difference between the two is due to "
        "the gains and offsets alone.",
    ),
    recipe=_derived_recipe("sim_seed1", seed=11, gain_sigma=0.5, offset_sd=1.0),
    build=_derived("sim_seed1", lambda s: subject_gain_offset(s, 11, 0.5, 1.0),
                   {"seed": 11, "gain_sigma": 0.5, "offset_sd": 1.0}),
))

_add(SetSpec(
    name="sim_channel_subset", real=False,
    source="sim_seed1, channels selected",
    label="as sim_seed1",
    grouping="as sim_seed1",
    made="sim_seed1's segments restricted (Segments.select_channels) to 16 of the 50 channels: "
         "myo acceleration and gyroscope (6 of 17: no orientation, no EMG), epoc gyro_x/gyro_y "
         "(2 of 21: no EEG, no affective scores), kinect face pitch/yaw, lean x/y, right hand "
         "x/y/z and audio (8 of 12)",
    caveats=(
        _SIM,
        "Post-hoc selection, paired with sim_seed1: a difference is due to the channels alone.",
        "Left-handed simulated subjects lose their dominant-hand Kinect channels (right hand "
        "kept for everyone).",
    ),
    recipe=_derived_recipe("sim_seed1", channels=list(CHANNEL_SUBSET)),
    build=_derived("sim_seed1", lambda s: s.select_channels(list(CHANNEL_SUBSET)),
                   {"channels": list(CHANNEL_SUBSET)}),
))

_add(SetSpec(
    name="sim_two_sensors", real=False,
    source="sim_seed1, one sensor dropped",
    label="as sim_seed1",
    grouping="as sim_seed1",
    made="sim_seed1's segments with the Kinect's 12 channels dropped: myo (17) and epoc (21), "
         "38 channels, two sensors",
    caveats=(
        _SIM,
        "Post-hoc selection, paired with sim_seed1.",
        "Speech, the one cue of every request, is then seen only through jaw-EMG artefacts in "
        "temporal EEG channels; torso lean and the face only through Epoc head rates.",
    ),
    recipe=_derived_recipe("sim_seed1", dropped_sensor="kinect"),
    build=_derived("sim_seed1", lambda s: s.select_channels(
        [c for c, x in zip(s.channels.tolist(), s.sensors.tolist()) if x != "kinect"]),
        {"dropped_sensor": "kinect"}),
))

_add(SetSpec(
    name="sim_missing_cues", real=False,
    source="earlyturn.data.simulator, three parameter groups, seeds 3, 4, 5",
    label="1 = requesting, 0 = operating",
    grouping="8 simulated subjects: sub-01..03 all cues, sub-04..06 no torso lean and no gaze "
             "shift, sub-07..08 no arm reach and no hand gesture",
    made="three simulate() runs (3 x 3 trials seed 3 default; 3 x 3 seed 4 with "
         "lean_probability=(0,0), head_turner_fraction=0, looker_gaze_probability=(0,0); "
         "2 x 3 seed 5 with arm_probability=(0,0), gesture_probability=(0,0)), subjects "
         "renumbered, all recordings cut together as `earlyturn segment` does",
    caveats=(
        _SIM,
        "The cues are removed from the generative model (their probability is 0), not zeroed "
        "in channels: the sensors still show the operating motion and the distractors "
        "(glances, look-ups, reaches) that resemble the missing cues.",
        "The requesting state starts at the earliest cue present (the paper's annotation "
        "rule), so for sub-04..06 the segments begin with the arm movement: what changes is "
        "which channels carry the early evidence, not a blank start.",
        "Speech cannot be removed by a parameter (every request has a spoken command).",
    ),
    recipe=_sim_recipe(_missing_groups),
    build=_sim_build(_missing_groups, "sim_missing_cues"),
))

_add(SetSpec(
    name="sim_distractors", real=False,
    source="earlyturn.data.simulator, stronger distractors, seed 6",
    label="1 = requesting, 0 = operating",
    grouping="8 simulated subjects",
    made="simulate(subjects=8, trials=3, seed=6) with every distractor rate x3 (glance 18, "
         "look_up 4.5, posture 3, reach 3.6, talk 2.4, nurse_voice 1.8, clatter 6 per min), "
         "handback and nurse-echo probability 1, glance yaw 27 / pitch 15 deg, look-ups "
         "0.6-1.2 of the subject's gaze cue; cut as `earlyturn segment`",
    caveats=(
        _SIM,
        "In this simulator most distractors show on two sensors (head motion: Kinect face and "
        "Epoc gyro/EEG; reach and handback: Myo and Kinect hands; talk: Kinect audio and "
        "EEG jaw EMG); posture (Kinect lean), nurse voice and clatter (Kinect audio) are the "
        "single-sensor ones. Distractors strictly on one sensor at a time are in turn_taking.",
    ),
    recipe=_sim_recipe(_distractor_groups),
    build=_sim_build(_distractor_groups, "sim_distractors"),
))

_add(SetSpec(
    name="turn_taking", real=False,
    source="benchmarks/robustness/turn_taking.py (our own independent generator), seed 0",
    label="1 = turn (cues arrive), 0 = background",
    grouping="10 simulated subjects u01..u10, 4 trials each",
    made="turn_taking.generate(TurnTakingParams(), seed=0): sensors wristband (12 ch), headset "
         "(16), camera (8) at 25 frames/s; 1,000 segments, 40 % turns; subject gains and "
         "offsets per channel; cues camera -> wristband -> headset; 3 subjects lack one cue; "
         "75 % of background segments have a cue-like distractor on one sensor",
    caveats=(
        "Simulated by our own stand-in for a user's file, written from a short description "
        "only; its parameters were fixed before any evaluation. It is not anyone's real data.",
        "Background segments all have the median turn length (the paper's convention).",
        "Cues and distractors are the same pattern at the same amplitude: a single sensor "
        "cannot separate the classes, by construction; the timing of the cues (fixed order) "
        "is the other clue.",
    ),
    recipe=lambda ctx: {"version": turn_taking.VERSION,
                        "parameters": dataclasses.asdict(_turn_params(ctx)), "seed": 0},
    build=lambda ctx: turn_taking.generate(_turn_params(ctx), seed=0),
))

#: Shipped aeon data looked at and not converted, with the reason.
SKIPPED: dict[str, dict[str, str]] = {
    "daphnet_s06r02e0": {
        "source": "Daphnet freezing of gait, excerpt S06R02E0, shipped in the aeon wheel "
                  "(Daphnet_S06R02E0/S06R02E0.csv; aeon 1.6 deprecates its loader)",
        "reason": "no positives: is_anomaly is 0 in all 7,040 samples (110 s at 64 Hz of 9 "
                  "accelerometer channels); the excerpt holds no freeze episode (aeon's own "
                  "deprecation note says so), so there is no onset to detect early",
    },
    "japanese_vowels": {
        "source": "UCI JapaneseVowels, shipped in the aeon wheel",
        "reason": "the class is the speaker (9 speakers, one vowel /ae/): a binary task would "
                  "have to group speakers, and leave-one-subject-out would then test a class "
                  "never seen in training; no subject grouping is possible",
    },
    "pickup_gesture_wiimote_z": {
        "source": "PickupGestureWiimoteZ, shipped in the aeon wheel",
        "reason": "one gesture (pick-up) by 10 subjects and the class is the subject: there is "
                  "no event class to detect, and no grouping that keeps subjects apart",
    },
    "others": {
        "source": "the other shipped aeon datasets",
        "reason": "not sensor time series of an action or event: shape outlines (ArrowHead, "
                  "OSULeaf), electricity demand or appliance power (ItalyPowerDemand, ACSF1, "
                  "ElectricDevices), forecasting and regression series (Airline, Lynx, "
                  "Covid3Month, CardanoSentiment, ...), a single ECG-like anomaly series "
                  "(KDD-TSAD_135), unit-test data; none has subjects or a binary early task "
                  "without inventing one",
    },
}


def _key(recipe: dict) -> str:
    blob = json.dumps([RECIPE_VERSION, recipe], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _describe(spec: SetSpec, seg: Segments, meta: dict, key: str, recipe: dict, path: Path,
              seconds: float) -> dict:
    s = seg.summary()
    per_class = {str(k): v for k, v in s["per_class"].items()}
    return {
        "name": spec.name, "real": spec.real, "simulated": not spec.real, "source": spec.source,
        "file": path.name, "key": key,
        "n_segments": s["n_segments"], "n_subjects": s["n_subjects"],
        "subjects": [str(x) for x in s["subjects"]], "n_trials": s["n_trials"],
        "n_channels": s["n_channels"], "sensors": list(seg.sensor_names),
        "channels_per_sensor": s["channels_per_sensor"], "channels": seg.channels.tolist(),
        "per_class": per_class,
        "positive_fraction": round(float(np.mean(seg.y == 1)), 4),
        "frame_rate": s["frame_rate"], "length_frames": s["length_frames"],
        "length_frames_per_class": {str(k): v for k, v in s["length_frames_per_class"].items()},
        "label": spec.label, "grouping": spec.grouping, "made": spec.made,
        "caveats": list(spec.caveats), "recipe": recipe, "details": meta,
        "build_seconds": round(seconds, 2),
    }


def build_set(name: str, ctx: Context) -> dict:
    """Build (or reuse) one set in ``ctx.out``; returns its ``sets.json`` entry."""
    if name not in SETS:
        raise ValueError(f"make_sets: unknown set {name!r}; known: {list(SETS)}")
    spec = SETS[name]
    path = ctx.out / f"{name}.npz"
    recipe = spec.recipe(ctx)
    key = _key(recipe)
    old = ctx.entries.get(name)
    if (not ctx.force and path.exists() and old is not None and old.get("key") == key):
        if name not in ctx.built:
            ctx.built[name] = Segments.load(path)
        _say(f"  {name}: up to date ({path})")
        return old
    _say(f"  {name}: building ({'real' if spec.real else 'simulated'}: {spec.source})")
    t0 = time.perf_counter()
    seg, meta = spec.build(ctx)
    seconds = time.perf_counter() - t0
    seg.save(path)
    ctx.built[name] = seg
    entry = _describe(spec, seg, meta, key, recipe, path, seconds)
    ctx.entries[name] = entry
    _say(f"  {name}: wrote {path}: {seg!r} in {seconds:.1f} s")
    return entry


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, indent=2, default=str)
        fh.write("\n")
    os.replace(tmp, path)


def read_sets_json(out: Path) -> dict:
    """``sets.json`` of ``out`` (an empty description when there is none)."""
    p = out / "sets.json"
    if p.exists():
        return json.loads(p.read_text(encoding="utf-8"))
    return {"sets": {}, "skipped": {}}


def make_sets(out: str | os.PathLike | None = None, names: Sequence[str] | None = None, *,
              tiny: bool = False, jobs: int = 1, progress: bool = True, force: bool = False,
              keep_recordings: bool = False) -> dict:
    """Build the named sets (all by default) in ``out`` and write ``sets.json``.

    Returns
    -------
    dict
        The content of ``sets.json``: ``{"sets": {name: entry}, "skipped": {...}, ...}``.
    """
    out = Path(out) if out is not None else default_out()
    out.mkdir(parents=True, exist_ok=True)
    doc = read_sets_json(out)
    ctx = Context(out=out, tiny=tiny, jobs=jobs, progress=progress, force=force,
                  keep_recordings=keep_recordings, entries=dict(doc.get("sets", {})))
    todo = list(names) if names else list(SETS)
    unknown = [n for n in todo if n not in SETS]
    if unknown:
        raise ValueError(f"make_sets: unknown sets {unknown}; known: {list(SETS)}")
    t0 = time.perf_counter()
    for i, name in enumerate(todo):
        _say(f"[{i + 1}/{len(todo)}] {name}")
        build_set(name, ctx)
        doc = {"format": "earlyturn.robustness/1", "tiny": tiny,
               "sets": {n: ctx.entries[n] for n in SETS if n in ctx.entries},
               "skipped": SKIPPED}
        _write_json(out / "sets.json", doc)  # after every set: an interrupted run keeps its work
    work = out / "_recordings"
    if work.exists() and not keep_recordings and not any(work.rglob("*.xdf")):
        shutil.rmtree(work, ignore_errors=True)
    _say(f"done in {time.perf_counter() - t0:.1f} s: {out / 'sets.json'}")
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None,
                    help="output directory (default $EARLYTURN_CACHE/robustness or "
                         "~/.cache/earlyturn/robustness)")
    ap.add_argument("--sets", default=None, help=f"comma-separated subset of {','.join(SETS)}")
    ap.add_argument("--jobs", "-j", type=int, default=1,
                    help="processes for simulating and aligning (default 1: the machine is shared)")
    ap.add_argument("--force", action="store_true", help="rebuild even when up to date")
    ap.add_argument("--keep-recordings", action="store_true",
                    help="keep the simulated XDF recordings under OUT/_recordings")
    ap.add_argument("--tiny", action="store_true",
                    help="tiny simulated sets (a smoke run; do not evaluate on them)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--list", action="store_true", help="list the sets and exit")
    a = ap.parse_args(argv)
    if a.list:
        for name, spec in SETS.items():
            print(f"{name:20s} {'real' if spec.real else 'simulated':9s} {spec.source}")
        for name, sk in SKIPPED.items():
            print(f"{name:20s} {'skipped':9s} {sk['reason']}")
        return 0
    names = [s.strip() for s in a.sets.split(",") if s.strip()] if a.sets else None
    out = a.out if a.out is not None else default_out()
    make_sets(out, names, tiny=a.tiny, jobs=a.jobs, progress=not a.no_progress, force=a.force,
              keep_recordings=a.keep_recordings)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
