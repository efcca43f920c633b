"""A generative model of the paper's operating-room recordings (``docs/simulator.md``).

The recordings of Zhou & Wachs are not public. This simulator writes datasets
with the same structure and the same difficulties, in exactly the recording
format of :mod:`earlyturn.data.recordings`, so simulated and real data take
one path. Every parameter is fixed in :class:`SimulatorParams` from the paper's
description (section III) and physical reasoning, *before* any method is
evaluated on it; ``docs/simulator.md`` gives each value and its reason. Do not
tune them to make a method look good: change :data:`SIMULATOR_VERSION` and the
document with any change.

What it models, in brief:

- a trial is the procedure of :mod:`context.workflow`: ~14 requests in step
  order, operating periods between them whose motion depends on the step
  (cutting, clamping, dissecting, retracting, suturing, tying);
- a request is a set of cues with their own timing -- torso lean and gaze/head
  shift early, arm movement, then the spoken command and a hand gesture late --
  and the annotated requesting state runs from the earliest cue to the end of
  the latest (section III-C), with annotation jitter;
- subjects differ (head-turner or field-looker, dominant arm, amplitudes,
  timing, pace) and trials differ (learning, Myo re-donned, random draws);
- operating periods hold distractors that resemble partial cues: looking up,
  posture shifts, reaching, handing back and receiving instruments, talking
  without requesting, the nurse's voice, instrument clatter;
- each cue shows only in the channels a real sensor would show it in, with
  noise, drift, artefacts (blinks, jaw EMG in temporal EEG, electrode pops),
  timestamp jitter, per-device clock offsets, and dropouts (Myo BLE packet loss,
  Epoc packet loss, Kinect face-tracking loss at large head yaw and body
  tracking loss when the nurse steps in).

Deterministic from the seed: subject ``s`` trial ``r`` uses the child
``SeedSequence(seed).spawn`` streams, so ``n_jobs`` does not change the output.

Examples
--------
>>> import tempfile, pathlib
>>> out = simulate(pathlib.Path(tempfile.mkdtemp()) / "ds", subjects=1, trials=1,
...                params=SimulatorParams(trial_min_s=40.0, trial_max_s=60.0), progress=False)
>>> sorted(p.name for p in (out / "sub-01").iterdir())  # doctest: +NORMALIZE_WHITESPACE
['sub-01_run-1_cues.tsv', 'sub-01_run-1_events.tsv', 'sub-01_run-1_recording.xdf']
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from context.workflow import abdominal_incision_closure
from evidence.files import atomic_write_text

from .channels import EEG_LABELS, STREAM_ORDER, STREAMS
from .recordings import Events, Recording, write_recording
from .xdf import XDFStream

__all__ = ["SIMULATOR_VERSION", "SimulatorParams", "SubjectStyle", "simulate", "simulate_trial",
           "draw_subject", "CUES", "DISTRACTORS"]

#: Bump with any change to the model or its parameters (it keys the dataset cache), and add a
#: line to the history in ``docs/simulator.md``. 1.1: whole-Kinect losses.
SIMULATOR_VERSION = "1.1"

#: Request cues of the paper (section III-C), in their nominal order of onset.
CUES: tuple[str, ...] = ("torso", "gaze", "arm", "speech", "hand")

#: Operating-state events that resemble partial cues.
DISTRACTORS: tuple[str, ...] = ("glance", "look_up", "posture", "reach", "handback", "receive",
                                "talk", "nurse_voice", "clatter")

_FS = 100.0  # latent grid, Hz: above every motion bandwidth we model (< 5 Hz)


@dataclass(frozen=True)
class SimulatorParams:
    """Every number of the generative model. See ``docs/simulator.md`` for the reasons.

    Times in seconds, angles in degrees, distances in metres, rates per minute.
    """

    # --- trial structure (paper III-A) ---
    trial_min_s: float = 180.0            # "each trial takes 3 to 7 minutes"
    trial_max_s: float = 420.0
    lead_in_s: tuple[float, float] = (4.0, 9.0)  # operating before the first request
    pace_sigma: float = 0.18              # log-sd of a subject's working pace
    work_sigma: float = 0.30              # log-sd of one step's working time
    learning: float = 0.20                # trial 1 is this much slower than trial 5
    delivery_s: tuple[float, float] = (1.2, 2.8)  # request end -> instrument in hand
    # --- request timing (paper III-C, V-A: median ~2 s = 40 frames) ---
    request_median_s: float = 2.0
    subject_duration_sigma: float = 0.12  # log-sd of a subject's median request duration
    request_duration_sigma: float = 0.22  # log-sd of one request around the subject median
    request_bounds_s: tuple[float, float] = (0.8, 5.0)
    timing_shift_sigma: float = 0.04      # subject shift of the mid/late cues (fraction of D)
    annotation_jitter_s: float = 0.10     # sd of the annotator's onset/offset error (2 frames)
    # cue windows as fractions of the request: (start lo, start hi, end lo, end hi)
    cue_torso: tuple[float, float, float, float] = (0.00, 0.12, 0.55, 0.85)
    cue_gaze: tuple[float, float, float, float] = (0.00, 0.15, 0.45, 0.80)
    cue_arm: tuple[float, float, float, float] = (0.18, 0.40, 0.75, 0.95)
    cue_speech: tuple[float, float, float, float] = (0.50, 0.72, 0.80, 0.97)
    cue_hand: tuple[float, float, float, float] = (0.58, 0.80, 0.92, 1.00)
    # --- subject styles (paper VI: head-turners vs field-lookers) ---
    head_turner_fraction: float = 0.5
    right_handed_fraction: float = 0.85
    turner_gaze_probability: tuple[float, float] = (0.85, 1.0)
    looker_gaze_probability: tuple[float, float] = (0.3, 0.7)  # they keep to the field
    turner_yaw: tuple[float, float] = (25.0, 60.0)
    turner_pitch: tuple[float, float] = (10.0, 25.0)
    looker_yaw: tuple[float, float] = (2.0, 8.0)
    looker_pitch: tuple[float, float] = (3.0, 10.0)
    lean_probability: tuple[float, float] = (0.55, 0.95)
    lean_forward: tuple[float, float] = (2.0, 8.0)
    lean_side: tuple[float, float] = (1.0, 5.0)
    arm_probability: tuple[float, float] = (0.6, 0.95)  # hands may stay busy in the field
    arm_extension: tuple[float, float] = (0.55, 1.0)  # fraction of a full reach to the nurse
    intensity_sigma: float = 0.5          # log-sd of how strongly one request is embodied
    gesture_probability: tuple[float, float] = (0.4, 0.9)
    gesture_roll: tuple[float, float] = (40.0, 90.0)  # supination, palm up
    loudness: tuple[float, float] = (0.35, 0.8)
    amplitude_sigma: float = 0.25         # log-sd of one cue's amplitude around the style
    # --- distractors in the operating state (per minute, before subject scaling) ---
    rate_glance: float = 6.0              # quick head movements within the field / to the team
    glance_yaw: float = 18.0
    glance_pitch: float = 10.0
    rate_look_up: float = 1.5
    rate_posture: float = 1.0
    rate_reach: float = 1.2
    rate_talk: float = 0.8
    rate_nurse_voice: float = 0.6
    rate_clatter: float = 2.0
    handback_probability: float = 0.5     # per operating period: used instrument handed back
    nurse_echo_probability: float = 0.6   # the nurse repeats the instrument name on delivery
    distractor_rate_sigma: float = 0.3    # log-sd of a subject's distractor rates
    look_up_scale: tuple[float, float] = (0.3, 0.9)  # of the subject's gaze-cue amplitude
    # --- operating motion ---
    vigor: tuple[float, float] = (0.7, 1.3)
    work_scale: float = 0.9               # nominal step times of context.workflow, scaled
    bout_level: float = 0.5               # working envelope: mean level and sd (OU, 2.5 s)
    bout_sd: float = 0.5
    activity_fade: tuple[float, float] = (0.3, 0.8)  # of D: work fades out into the request
    # --- sensors: noise, drift, artefacts ---
    myo_orientation_noise: float = 0.6
    myo_yaw_drift: float = 0.3            # deg / sqrt(s): no magnetometer
    myo_accel_noise: float = 0.015
    myo_gyro_noise: float = 2.0
    myo_gyro_bias: float = 1.5
    emg_gain: float = 55.0                # int8 units at full activation
    emg_floor: float = 2.5
    emg_rotation_sigma: float = 20.0      # deg: armband re-donned each trial
    eeg_noise: tuple[float, float] = (8.0, 20.0)  # uV, per channel per trial (contact)
    eeg_blink_rate: float = 15.0
    eeg_blink_uv: float = 120.0
    eeg_jaw_uv: float = 25.0              # speech EMG in temporal channels
    eeg_motion_uv: float = 0.3            # uV per deg/s of head rotation (either sign)
    eeg_pop_rate: float = 0.3
    epoc_gyro_noise: float = 1.5
    kinect_face_noise: float = 2.5
    kinect_face_loss_yaw: tuple[float, float] = (45.0, 65.0)
    kinect_hand_noise: float = 0.015
    kinect_lean_noise: float = 0.7
    kinect_audio_floor: float = 0.03
    # --- timing and dropouts ---
    jitter_s: tuple[float, float, float] = (0.002, 0.001, 0.004)  # myo, epoc, kinect
    clock_offset_s: float = 3.0           # device clock offsets U(-x, x)
    clock_drift_ppm: float = 30.0
    clock_interval_s: float = 5.0         # LabRecorder's ClockOffset period
    myo_loss_rate: float = 2.0            # per minute, mean 0.25 s
    myo_loss_mean_s: float = 0.25
    myo_long_loss_probability: float = 0.2  # per trial, 3-8 s
    epoc_loss_rate: float = 1.0
    epoc_loss_mean_s: float = 0.2
    kinect_body_loss_rate: float = 0.5
    kinect_body_loss_at_delivery: float = 0.15  # nurse's arm occludes the surgeon
    kinect_face_loss_rate: float = 1.0
    kinect_loss_rate: float = 0.15        # whole Kinect (USB bandwidth / SDK restart), ~1.5 s
    kinect_loss_mean_s: float = 1.5

    def key(self) -> str:
        """A short hash of the version and every parameter (the cache key)."""
        blob = json.dumps([SIMULATOR_VERSION, dataclasses.asdict(self)], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SubjectStyle:
    """How one simulated subject requests and works (drawn by :func:`draw_subject`)."""

    subject: int
    right_handed: bool
    head_turner: bool
    gaze_probability: float
    gaze_yaw: float
    gaze_pitch: float
    lean_probability: float
    lean_forward: float
    lean_side: float
    arm_probability: float
    arm_extension: float
    gesture_probability: float
    gesture_roll: float
    loudness: float
    duration_median: float
    timing_shift: float
    pace: float
    distractor_scale: float
    vigor: float
    face_loss_yaw: float
    age: int


def _u(rng: np.random.Generator, lohi: tuple[float, float]) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def draw_subject(subject: int, rng: np.random.Generator, p: SimulatorParams) -> SubjectStyle:
    """Draw one subject's style from the population of :class:`SimulatorParams`."""
    turner = bool(rng.random() < p.head_turner_fraction)
    return SubjectStyle(
        subject=subject,
        right_handed=bool(rng.random() < p.right_handed_fraction),
        head_turner=turner,
        gaze_probability=_u(rng, p.turner_gaze_probability if turner
                            else p.looker_gaze_probability),
        gaze_yaw=_u(rng, p.turner_yaw if turner else p.looker_yaw),
        gaze_pitch=_u(rng, p.turner_pitch if turner else p.looker_pitch),
        lean_probability=_u(rng, p.lean_probability),
        lean_forward=_u(rng, p.lean_forward),
        lean_side=_u(rng, p.lean_side),
        arm_probability=_u(rng, p.arm_probability),
        arm_extension=_u(rng, p.arm_extension),
        gesture_probability=_u(rng, p.gesture_probability),
        gesture_roll=_u(rng, p.gesture_roll),
        loudness=_u(rng, p.loudness),
        duration_median=p.request_median_s * float(np.exp(rng.normal(0, p.subject_duration_sigma))),
        timing_shift=float(rng.normal(0, p.timing_shift_sigma)),
        pace=float(np.exp(rng.normal(0, p.pace_sigma))),
        distractor_scale=float(np.exp(rng.normal(0, p.distractor_rate_sigma))),
        vigor=_u(rng, p.vigor),
        face_loss_yaw=_u(rng, p.kinect_face_loss_yaw),
        age=int(np.clip(np.rint(rng.normal(25.7, 2.93)), 20, 31)),  # paper: 20-31, 25.7 +- 2.93
    )


# ------------------------------------------------------------------ timeline

@dataclass
class _Trial:
    duration: float
    requests: list[dict]          # onset, D, instrument, step, cues{name: (t0, t1, amp)}
    periods: list[tuple[float, float, str]]  # operating periods: start, end, activity
    distractors: list[tuple[str, float, float, float]]  # name, t0, t1, amplitude


_ACTIVITIES = {  # frequency Hz, forearm roll/pitch amplitude deg, EMG (flexor, extensor, rotator)
    "preparing": (0.3, (4.0, 3.0), (0.10, 0.05, 0.05)),
    "cutting": (0.45, (5.0, 8.0), (0.45, 0.10, 0.10)),
    "clamping": (0.35, (10.0, 5.0), (0.55, 0.20, 0.10)),
    "dissecting": (0.8, (8.0, 6.0), (0.40, 0.30, 0.15)),
    "retracting": (0.15, (3.0, 3.0), (0.50, 0.10, 0.05)),
    "suturing": (0.7, (28.0, 8.0), (0.35, 0.15, 0.45)),
    "tying": (2.0, (15.0, 10.0), (0.40, 0.40, 0.30)),
}


def _timeline(style: SubjectStyle, trial: int, rng: np.random.Generator, p: SimulatorParams
              ) -> _Trial:
    proc = abdominal_incision_closure()
    steps = proc.steps
    reqs = proc.sample_requests(rng)
    learn = 1.0 + p.learning * (1.0 - trial / 4.0) if trial < 5 else 1.0
    # working time after each request: the step's work shared by its instruments
    share = []
    for step, _ in reqs:
        s = steps[step]
        share.append(s.work * p.work_scale / len(s.instruments) * style.pace * learn
                     * float(np.exp(rng.normal(0, p.work_sigma))))
    lead = _u(rng, p.lead_in_s)
    D = np.clip(style.duration_median * np.exp(rng.normal(0, p.request_duration_sigma, len(reqs))),
                *p.request_bounds_s)
    deliver = rng.uniform(*p.delivery_s, len(reqs))
    op = np.array([lead] + [deliver[i] + share[i] for i in range(len(reqs))])
    total = op.sum() + D.sum()
    lo, hi = p.trial_min_s, p.trial_max_s
    if total < lo or total > hi:  # the paper's 3-7 min is a hard range: rescale work only
        target = float(np.clip(total, lo + 1.0, hi - 1.0))
        op = op * (target - D.sum()) / op.sum()
    t = 0.0
    out_reqs, periods = [], []
    activity = "preparing"
    for i, (step, instr) in enumerate(reqs):
        periods.append((t, t + op[i], activity))
        t += op[i]
        out_reqs.append({"onset": t, "D": float(D[i]), "instrument": instr, "step": step,
                         "delivery": float(min(deliver[i], op[i + 1] * 0.9))})
        t += D[i]
        activity = steps[step].activity
    periods.append((t, t + op[-1], activity))
    t += op[-1]
    tr = _Trial(duration=float(t), requests=out_reqs, periods=periods, distractors=[])
    for r in out_reqs:
        r["cues"] = _request_cues(r["D"], style, rng, p)
    _distractors(tr, style, rng, p)
    return tr


def _request_cues(D: float, style: SubjectStyle, rng: np.random.Generator, p: SimulatorParams
                  ) -> dict[str, tuple[float, float, float]]:
    """Cue windows (relative to the request onset) and amplitudes for one request."""
    windows = {"torso": p.cue_torso, "gaze": p.cue_gaze, "arm": p.cue_arm,
               "speech": p.cue_speech, "hand": p.cue_hand}
    present = {"torso": rng.random() < style.lean_probability,
               "gaze": rng.random() < style.gaze_probability,
               "arm": rng.random() < style.arm_probability,
               "speech": True, "hand": rng.random() < style.gesture_probability}
    raw = {}
    for name, (s0, s1, e0, e1) in windows.items():
        if not present[name]:
            continue
        shift = style.timing_shift if name in ("arm", "speech", "hand") else 0.0
        a = rng.uniform(s0, s1) + shift
        b = max(rng.uniform(e0, e1) + shift, a + 0.15)
        raw[name] = (a, b)
    # the annotation spans the earliest cue start to the latest cue end: map that to [0, D]
    lo = min(a for a, _ in raw.values())
    hi = max(b for _, b in raw.values())
    # one request is more embodied than another: a shared scale on the non-verbal cues
    intensity = float(np.exp(rng.normal(0, p.intensity_sigma)))
    out = {}
    for n, (a, b) in raw.items():
        amp = float(np.exp(rng.normal(0, p.amplitude_sigma)))
        if n != "speech":
            amp *= intensity
        out[n] = ((a - lo) / (hi - lo) * D, (b - lo) / (hi - lo) * D, amp)
    return out


def _distractors(tr: _Trial, style: SubjectStyle, rng: np.random.Generator, p: SimulatorParams
                 ) -> None:
    sc = style.distractor_scale
    rates = {"glance": p.rate_glance, "look_up": p.rate_look_up, "posture": p.rate_posture,
             "reach": p.rate_reach,
             "talk": p.rate_talk, "nurse_voice": p.rate_nurse_voice, "clatter": p.rate_clatter}
    lengths = {"glance": (0.4, 1.2), "look_up": (0.6, 2.0), "posture": (1.0, 3.0),
               "reach": (0.8, 1.6),
               "talk": (0.5, 2.5), "nurse_voice": (0.5, 2.0), "clatter": (0.08, 0.3),
               "handback": (0.8, 1.4), "receive": (0.7, 1.2)}
    out = tr.distractors
    for i, (a, b, _) in enumerate(tr.periods):
        span = b - a
        for name, rate in rates.items():
            n = rng.poisson(rate * sc * span / 60.0)
            for _ in range(n):
                L = _u(rng, lengths[name])
                if span <= L + 0.4:
                    continue
                t0 = rng.uniform(a + 0.2, b - L - 0.2)
                out.append((name, t0, t0 + L, float(np.exp(rng.normal(0, p.amplitude_sigma)))))
        if i >= 1:  # after request i-1: receive the instrument (and the nurse may name it)
            r = tr.requests[i - 1]
            t0 = a + r["delivery"]
            L = _u(rng, lengths["receive"])
            if t0 + L < b:
                out.append(("receive", t0 - 0.3, t0 - 0.3 + L, 1.0))
                if rng.random() < p.nurse_echo_probability:
                    out.append(("nurse_voice", t0 - 0.6, t0 + 0.1, 1.0))
        if i >= 1 and rng.random() < p.handback_probability and span > 6.0:
            L = _u(rng, lengths["handback"])
            t0 = rng.uniform(a + 2.0, b - L - 0.5)
            out.append(("handback", t0, t0 + L, 1.0))


# ------------------------------------------------------------------ latent signals

def _bump(n: int, rise: float = 0.3) -> np.ndarray:
    """A plateau window with raised-cosine edges, ``n`` points, edges ``rise`` of the length."""
    if n <= 0:
        return np.zeros(0)
    x = (np.arange(n) + 0.5) / n
    r = max(min(rise, 0.5), 1e-3)
    w = np.ones(n)
    up, dn = x < r, x > 1 - r
    w[up] = 0.5 - 0.5 * np.cos(np.pi * x[up] / r)
    w[dn] = 0.5 - 0.5 * np.cos(np.pi * (1 - x[dn]) / r)
    return w


def _add(sig: np.ndarray, t0: float, t1: float, amp: float | np.ndarray, rise: float = 0.3
         ) -> None:
    i0, i1 = int(max(t0 * _FS, 0)), int(min(t1 * _FS, sig.shape[0]))
    if i1 > i0:
        w = _bump(i1 - i0, rise)
        sig[i0:i1] += w[:, None] * amp if sig.ndim == 2 else w * amp


def _ou(rng: np.random.Generator, n: int, tau: float, sd: float, fs: float = _FS,
        shape: tuple[int, ...] = ()) -> np.ndarray:
    """Ornstein-Uhlenbeck noise, stationary sd ``sd``, time constant ``tau`` s."""
    a = np.exp(-1.0 / (tau * fs))
    e = rng.normal(0, sd * np.sqrt(1 - a * a), (n, *shape))
    e[0] = rng.normal(0, sd, shape)
    return lfilter([1.0], [1.0, -a], e, axis=0)


def _syllables(n_syl: int, rng: np.random.Generator, L: int) -> np.ndarray:
    """Speech envelope of ``n_syl`` syllables over ``L`` grid points (4-5 Hz modulation)."""
    x = np.linspace(0, 1, L, endpoint=False)
    env = np.zeros(L)
    for k in range(n_syl):
        c = (k + 0.5) / n_syl
        w = 0.55 / n_syl
        env += np.clip(1 - ((x - c) / w) ** 2, 0, None) * rng.uniform(0.7, 1.0)
    return np.clip(env, 0, 1)


_SYLLABLES = {"scalpel": 2, "hemostat": 3, "forceps": 2, "retractor": 3, "scissors": 2,
              "needle": 2}


def _latents(tr: _Trial, style: SubjectStyle, rng: np.random.Generator, p: SimulatorParams
             ) -> dict[str, np.ndarray]:
    n = int(np.ceil(tr.duration * _FS)) + 2
    t = np.arange(n) / _FS
    side = 1.0  # the nurse stands on the dominant side: +yaw, +lean_side, +lateral reach
    L: dict[str, np.ndarray] = {}
    lean = np.zeros((n, 2))  # forward, toward nurse (deg)
    lean[:, 0] = rng.uniform(6, 14) + _ou(rng, n, 3.0, 0.8)
    lean[:, 1] = rng.uniform(-2, 2) + _ou(rng, n, 4.0, 0.6)
    head = np.zeros((n, 3))  # yaw (+ toward nurse), pitch (+ up), roll
    head[:, 0] = _ou(rng, n, 1.5, 3.0)
    head[:, 1] = rng.uniform(-40, -28) + _ou(rng, n, 1.5, 2.5)
    head[:, 2] = rng.uniform(-4, 4) + _ou(rng, n, 3.0, 1.5)
    reach = np.zeros(n)      # dominant arm extension toward the nurse, 0..1
    gesture = np.zeros(n)    # open palm up, 0..1
    grip = np.zeros((n, 3))  # EMG synergies: flexor, extensor, rotator (activation 0..1)
    speech = np.zeros(n)     # the surgeon's voice envelope
    other = np.zeros(n)      # nurse's voice, clatter
    fore = np.zeros((n, 3))  # forearm roll, pitch, yaw (deg) deviations from the field pose
    nond = np.zeros((n, 3))  # non-dominant hand offset (m)
    v = style.vigor

    for k, (a, b, act) in enumerate(tr.periods):
        f, (ra, pa), (e_fl, e_ex, e_ro) = _ACTIVITIES[act]
        # work starts once the instrument is in hand, and does not stop dead at the request:
        # the surgeon finishes the current motion during its first part (fade-out)
        if k >= 1:
            a = min(a + tr.requests[k - 1]["delivery"] + 0.3, b)
        fade = 0.0
        if k < len(tr.requests):
            fade = tr.requests[k]["D"] * rng.uniform(*p.activity_fade)
        i0, i1 = int(a * _FS), min(int((b + fade) * _FS), n)
        if i1 <= i0:
            continue
        tt = t[i0:i1]
        f1 = f * rng.uniform(0.8, 1.25)
        ph = rng.uniform(0, 2 * np.pi, 3)
        # work comes in bouts: an envelope that switches between busy and pausing
        bout = np.clip(p.bout_level + _ou(rng, i1 - i0, 2.5, p.bout_sd), 0.0, 1.0)
        ramp = np.clip((tt - t[i0]) / 0.8, 0, 1)  # pick up the work
        if fade > 0:
            ramp = ramp * np.clip((b + fade - tt) / fade, 0, 1)
        bout = bout * ramp
        osc = np.sin(2 * np.pi * f1 * tt + ph[0])
        fore[i0:i1, 0] += v * ra * bout * osc
        fore[i0:i1, 1] += v * pa * bout * np.sin(2 * np.pi * f1 * 0.5 * tt + ph[1])
        fore[i0:i1, 2] += v * 4.0 * bout * np.sin(2 * np.pi * f1 * 0.3 * tt + ph[2])
        burst = 0.5 + 0.5 * np.sin(2 * np.pi * f1 * tt + ph[0] + 0.7)
        grip[i0:i1, 0] += v * e_fl * bout * (0.6 + 0.4 * burst)
        grip[i0:i1, 1] += v * e_ex * bout * (0.6 + 0.4 * (1 - burst))
        grip[i0:i1, 2] += v * e_ro * bout * np.abs(osc)
        nond[i0:i1] += 0.02 * v * bout[:, None] * np.sin(2 * np.pi * f1 * tt[:, None]
                                                         + ph[None, :])
        if act in ("suturing", "tying"):  # two-handed work
            nond[i0:i1, 0] += 0.03 * v * bout * osc
        # the head follows the hands a little while working
        head[i0:i1, 0] += 2.0 * v * bout * np.sin(2 * np.pi * 0.2 * tt + ph[1])

    for r in tr.requests:
        t0 = r["onset"]
        c = r["cues"]
        if "torso" in c:
            a, b, amp = c["torso"]
            _add(lean, t0 + a, t0 + b, np.array([style.lean_forward, style.lean_side]) * amp, 0.35)
        if "gaze" in c:
            a, b, amp = c["gaze"]
            _add(head, t0 + a, t0 + b, np.array([side * style.gaze_yaw, style.gaze_pitch, 0.0])
                 * amp, 0.25)
        if "arm" in c:
            a, b, amp = c["arm"]
            _add(reach, t0 + a, t0 + b, min(style.arm_extension * amp, 1.0), 0.35)
            _add(grip, t0 + a, t0 + b, np.array([-0.25, 0.35, 0.1]) * min(amp, 1.5), 0.3)
        a, b, amp = c["speech"]
        i0, i1 = int((t0 + a) * _FS), min(int((t0 + b) * _FS), n)
        if i1 > i0:
            speech[i0:i1] += style.loudness * amp * _syllables(
                _SYLLABLES[r["instrument"]], rng, i1 - i0)
        if "hand" in c:
            a, b, amp = c["hand"]
            _add(gesture, t0 + a, t0 + b, min(amp, 1.3), 0.3)
            _add(grip, t0 + a, t0 + b, np.array([-0.1, 0.45, 0.35]) * amp, 0.3)

    for name, a, b, amp in tr.distractors:
        if name == "glance":  # a quick look elsewhere in the field or at the team
            _add(head, a, b, np.array([rng.uniform(-1, 1) * p.glance_yaw,
                                       rng.uniform(-0.4, 1) * p.glance_pitch, 0.0]) * amp, 0.3)
        elif name == "look_up":
            s = _u(rng, p.look_up_scale) * amp
            _add(head, a, b, np.array([side * style.gaze_yaw * s * rng.choice([1.0, -0.6]),
                                       style.gaze_pitch * s + 4.0, 0.0]), 0.3)
        elif name == "posture":
            _add(lean, a, b, np.array([rng.uniform(-3, 4), rng.uniform(-3, 3)]) * amp, 0.4)
        elif name in ("reach", "handback", "receive"):
            ext = {"reach": rng.uniform(0.3, 0.8), "handback": rng.uniform(0.6, 1.0),
                   "receive": rng.uniform(0.6, 1.0)}[name] * style.arm_extension
            _add(reach, a, b, ext * amp, 0.35)
            _add(grip, a, b, np.array([0.3 if name == "receive" else -0.1, 0.3, 0.1]) * amp, 0.3)
            if name == "receive":  # the nurse's hand meets the surgeon's: a glance at it
                _add(head, a, b, np.array([side * style.gaze_yaw * 0.4, style.gaze_pitch * 0.4,
                                           0.0]), 0.3)
        elif name == "talk":
            i0, i1 = int(a * _FS), min(int(b * _FS), n)
            if i1 > i0:
                speech[i0:i1] += style.loudness * amp * _syllables(
                    max(int((b - a) * 4), 1), rng, i1 - i0)
        elif name == "nurse_voice":
            i0, i1 = int(a * _FS), min(int(b * _FS), n)
            if i1 > i0:
                other[i0:i1] += rng.uniform(0.25, 0.6) * amp * _syllables(
                    max(int((b - a) * 4), 1), rng, i1 - i0)
        elif name == "clatter":
            _add(other, a, b, rng.uniform(0.2, 0.7) * amp, 0.1)

    reach = np.clip(reach, 0, 1.1)
    # forearm pose: reaching raises and turns the forearm, the gesture supinates it
    fore[:, 0] += style.gesture_roll * gesture + _ou(rng, n, 2.0, 3.0)
    fore[:, 1] += 30.0 * reach + _ou(rng, n, 2.0, 2.0)
    fore[:, 2] += side * 35.0 * reach + _ou(rng, n, 2.0, 2.0)
    L.update(lean=lean, head=head, reach=reach, gesture=gesture, fore=fore, nond=nond,
             grip=np.clip(grip + 0.06, 0.0, 1.2), speech=np.clip(speech, 0, 1.5), other=other,
             t=t)
    return L


# ------------------------------------------------------------------ rendering

def _intervals_mask(t: np.ndarray, iv: list[tuple[float, float]]) -> np.ndarray:
    m = np.zeros(t.shape, bool)
    for a, b in iv:
        m |= (t >= a) & (t < b)
    return m


def _losses(rng: np.random.Generator, dur: float, rate: float, mean: float
            ) -> list[tuple[float, float]]:
    k = rng.poisson(rate * dur / 60.0)
    starts = rng.uniform(0, dur, k)
    return [(float(s), float(s + rng.exponential(mean) + 0.03)) for s in starts]


def _interp(L: np.ndarray, ts: np.ndarray) -> np.ndarray:
    x = np.clip(ts * _FS, 0, L.shape[0] - 1.000001)
    i = x.astype(np.int64)
    w = x - i
    if L.ndim == 1:
        return L[i] * (1 - w) + L[i + 1] * w
    return L[i] * (1 - w)[:, None] + L[i + 1] * w[:, None]


def _deriv(x: np.ndarray) -> np.ndarray:
    return np.gradient(x, 1.0 / _FS, axis=0)


def _render(tr: _Trial, style: SubjectStyle, L: dict[str, np.ndarray], trial: int,
            rng: np.random.Generator, p: SimulatorParams, t_base: float
            ) -> tuple[list[XDFStream], list[tuple[str, float, float]]]:
    dur = tr.duration
    n_lat = L["t"].shape[0]
    dropouts: list[tuple[str, float, float]] = []
    # --- dropouts
    myo_loss = _losses(rng, dur, p.myo_loss_rate, p.myo_loss_mean_s)
    if rng.random() < p.myo_long_loss_probability:
        s = rng.uniform(0, dur - 8)
        myo_loss.append((s, s + rng.uniform(3, 8)))
    epoc_loss = _losses(rng, dur, p.epoc_loss_rate, p.epoc_loss_mean_s)
    body_loss = [(a, a + rng.uniform(0.5, 3.0)) for a, _ in _losses(
        rng, dur, p.kinect_body_loss_rate, 1.0)]
    for r in tr.requests:  # the nurse delivering can occlude the surgeon from the Kinect
        if rng.random() < p.kinect_body_loss_at_delivery:
            a = r["onset"] + r["D"] + r["delivery"] - 0.5
            body_loss.append((a, a + rng.uniform(0.4, 1.5)))
    face_loss = [(a, a + rng.uniform(0.3, 2.0)) for a, _ in _losses(
        rng, dur, p.kinect_face_loss_rate, 1.0)]
    dropouts += [("myo", a, b) for a, b in myo_loss] + [("epoc", a, b) for a, b in epoc_loss]
    kinect_loss = _losses(rng, dur, p.kinect_loss_rate, p.kinect_loss_mean_s)
    dropouts += [("kinect_body", a, b) for a, b in body_loss]
    dropouts += [("kinect_face", a, b) for a, b in face_loss]
    dropouts += [("kinect", a, b) for a, b in kinect_loss]
    body_loss += kinect_loss
    face_loss += kinect_loss

    # --- device clocks: offset(t) = o + d t; device time = true time - offset
    clocks = {}
    for dev in ("myo", "epoc", "kinect"):
        clocks[dev] = (rng.uniform(-p.clock_offset_s, p.clock_offset_s),
                       rng.uniform(-p.clock_drift_ppm, p.clock_drift_ppm) * 1e-6)
    jit = dict(zip(("myo", "epoc", "kinect"), p.jitter_s))

    def times(spec, loss):
        n = int(np.floor((dur - 0.02) * spec.srate))
        t = (np.arange(n) + rng.uniform(0.05, 0.95)) / spec.srate
        t = np.sort(t + rng.normal(0, jit[spec.sensor], n))
        t = t[(t > 0) & (t < dur)]
        if loss:
            t = t[~_intervals_mask(t, loss)]
        return t

    streams: list[XDFStream] = []

    def emit(name: str, t: np.ndarray, vals: np.ndarray) -> None:
        spec = STREAMS[name]
        o, d = clocks[spec.sensor]
        true = t_base + t
        sent = true - (o + d * true)
        ct = np.arange(sent[0] - 0.5, sent[-1] + p.clock_interval_s, p.clock_interval_s) \
            if len(sent) else np.zeros(0)
        cv = o + d * (ct + o) + rng.normal(0, 2e-5, ct.shape)
        streams.append(XDFStream(name, spec.type, spec.srate, spec.labels, sent,
                                 vals.astype(np.float32), ct, cv, units=spec.channel_units,
                                 source_id=f"sim-{name.lower()}",
                                 desc={"manufacturer": {"myo": "Thalmic Labs", "epoc": "Emotiv",
                                                        "kinect": "Microsoft"}[spec.sensor],
                                       "simulated": "true"}))

    # --- Myo IMU (forearm frame)
    fore = L["fore"].copy()
    fore[:, 2] += np.cumsum(rng.normal(0, p.myo_yaw_drift / np.sqrt(_FS), n_lat))  # yaw drift
    base = np.array([rng.uniform(-20, 20), rng.uniform(-25, -5), rng.uniform(-60, 60)])
    ori = base + fore
    # hand acceleration from the reach trajectory (m/s^2), in g
    reach_pos = L["reach"] * 0.45
    lin = _deriv(_deriv(reach_pos)) / 9.81
    t_imu = times(STREAMS["Myo-IMU"], myo_loss)
    o_s = _interp(ori, t_imu)
    roll, pitch = np.deg2rad(o_s[:, 0]), np.deg2rad(o_s[:, 1])
    acc = np.stack([-np.sin(pitch), np.sin(roll) * np.cos(pitch), np.cos(roll) * np.cos(pitch)], 1)
    acc[:, 0] += _interp(lin, t_imu)
    acc[:, 1] += 0.05 * _interp(_deriv(L["fore"][:, 0]), t_imu) / 100.0
    acc += rng.normal(0, p.myo_accel_noise, acc.shape)
    gyro = _interp(_deriv(fore), t_imu) + rng.normal(0, p.myo_gyro_bias, 3) \
        + rng.normal(0, p.myo_gyro_noise, (len(t_imu), 3))
    o_s = o_s + rng.normal(0, p.myo_orientation_noise, o_s.shape)
    o_s = (o_s + 180.0) % 360.0 - 180.0
    emit("Myo-IMU", t_imu, np.hstack([o_s, acc, gyro]))

    # --- Myo EMG: synergies projected onto 8 electrodes around the forearm
    t_emg = times(STREAMS["Myo-EMG"], myo_loss)
    rot = np.deg2rad(rng.normal(0, p.emg_rotation_sigma))
    ang = 2 * np.pi * np.arange(8) / 8 + rot
    pref = np.array([0.0, np.pi, np.pi / 2])  # flexors ventral, extensors dorsal, rotators
    gains = 0.15 + np.clip(np.cos(ang[None, :] - pref[:, None]), 0, None) ** 2  # (3, 8)
    act = _interp(L["grip"], t_emg) @ gains  # (n, 8)
    emg = act * p.emg_gain * rng.normal(0, 1, act.shape) + rng.normal(0, p.emg_floor, act.shape)
    emg += 1.5 * np.sin(2 * np.pi * 60.0 * t_emg)[:, None]  # mains hum, aliased at 200 Hz
    emit("Myo-EMG", t_emg, np.clip(np.rint(emg), -128, 127))

    # --- Epoc: head gyro, EEG, affective
    head = L["head"]
    hrate = _deriv(head)
    t_eeg = times(STREAMS["Epoc-EEG"], epoc_loss)
    g = _interp(hrate[:, :2], t_eeg) + rng.normal(0, p.epoc_gyro_noise, (len(t_eeg), 2)) \
        + rng.normal(0, 1.0, 2)
    emit("Epoc-Gyro", t_eeg, g)
    ne = len(t_eeg)
    sd = rng.uniform(*p.eeg_noise, 14)
    # 1/f-like background: integrated white noise with leak (AR(1) at 0.97) plus white
    bg = lfilter([1.0], [1.0, -0.97], rng.normal(0, 1, (ne, 14)), axis=0) * 0.25 \
        + rng.normal(0, 1, (ne, 14))
    eeg = 4200.0 + rng.normal(0, 60, 14) + bg * sd
    alpha = np.sin(2 * np.pi * rng.uniform(9, 11) * t_eeg)[:, None] * rng.uniform(2, 8, 14)
    eeg += alpha * np.array([lab in ("O1", "O2", "P7", "P8") for lab in EEG_LABELS])
    # blinks: frontal, ~150 ms
    frontal = np.array([{"AF3": 1.0, "AF4": 1.0, "F7": 0.6, "F8": 0.6, "F3": 0.5,
                         "F4": 0.5}.get(lab, 0.05) for lab in EEG_LABELS])
    blink = np.zeros(n_lat)
    for bt in rng.uniform(0, dur, rng.poisson(p.eeg_blink_rate * dur / 60)):
        _add(blink, bt, bt + 0.18, p.eeg_blink_uv * rng.uniform(0.6, 1.2), 0.5)
    eeg += _interp(blink, t_eeg)[:, None] * frontal
    # speech moves the jaw: EMG bursts in temporal/frontal-lateral channels
    temporal = np.array([{"T7": 1.0, "T8": 1.0, "F7": 0.7, "F8": 0.7, "FC5": 0.5,
                          "FC6": 0.5}.get(lab, 0.05) for lab in EEG_LABELS])
    sp = _interp(L["speech"], t_eeg)
    eeg += (p.eeg_jaw_uv * sp)[:, None] * temporal * rng.normal(0, 1, (ne, 14))
    # head rotation moves electrodes and cables
    hr = np.abs(_interp(hrate[:, 0], t_eeg)) + np.abs(_interp(hrate[:, 1], t_eeg))
    eeg += (p.eeg_motion_uv * hr)[:, None] * rng.normal(0.0, 1.0, 14)
    # electrode pops: a step that decays over ~1 s on one channel
    for pt in rng.uniform(0, dur, rng.poisson(p.eeg_pop_rate * dur / 60)):
        ch = rng.integers(14)
        after = t_eeg >= pt
        eeg[after, ch] += rng.normal(0, 150) * np.exp(-(t_eeg[after] - pt) / 1.0)
    emit("Epoc-EEG", t_eeg, eeg)
    t_aff = times(STREAMS["Epoc-Affective"], epoc_loss)
    aff = 0.5 + _ou(rng, len(t_aff), 30.0, 0.12, fs=2.0, shape=(5,))
    emit("Epoc-Affective", t_aff, np.clip(aff, 0, 1))

    # --- Kinect: face, body, audio
    t_face = times(STREAMS["Kinect-Face"], face_loss)
    hf = _interp(head, t_face)
    track = np.abs(hf[:, 0]) < style.face_loss_yaw  # the face tracker loses a profile view
    t_face, hf = t_face[track], hf[track]
    face = np.stack([hf[:, 2], hf[:, 1], hf[:, 0]], 1) + rng.normal(0, p.kinect_face_noise,
                                                                     hf.shape)
    emit("Kinect-Face", t_face, face)
    t_body = times(STREAMS["Kinect-Body"], body_loss)
    lean = _interp(L["lean"], t_body) + rng.normal(0, p.kinect_lean_noise, (len(t_body), 2))
    dom = 1.0 if style.right_handed else -1.0
    reach = _interp(L["reach"], t_body)
    field_pos = np.array([0.14, -0.08, 0.38])
    toward = np.array([0.28, 0.16, 0.12])
    dom_hand = field_pos + reach[:, None] * toward + _interp(L["nond"], t_body) * 0.3
    non_hand = field_pos * np.array([1, 1, 0.95]) + _interp(L["nond"], t_body)
    dom_hand[:, 0] *= dom
    non_hand[:, 0] *= -dom
    left, right = (non_hand, dom_hand) if style.right_handed else (dom_hand, non_hand)
    noise = rng.normal(0, p.kinect_hand_noise, (len(t_body), 6))
    emit("Kinect-Body", t_body, np.hstack([lean, left, right]) + np.hstack([np.zeros((len(t_body),
                                                                                      2)), noise]))
    t_aud = times(STREAMS["Kinect-Audio"], kinect_loss)
    aud = (p.kinect_audio_floor * (1 + 0.3 * rng.standard_normal(len(t_aud)))
           + _interp(L["speech"], t_aud) + _interp(L["other"], t_aud))
    emit("Kinect-Audio", t_aud, np.clip(aud, 0, 1))
    streams.sort(key=lambda s: STREAM_ORDER.index(s.name))
    return streams, dropouts


def simulate_trial(style: SubjectStyle, trial: int, seed: np.random.SeedSequence,
                   params: SimulatorParams | None = None
                   ) -> tuple[Recording, list[tuple[float, float, str, str, str]]]:
    """Simulate one trial of one subject.

    Parameters
    ----------
    style : SubjectStyle
    trial : int
        0-based trial number (learning makes later trials faster).
    seed : numpy.random.SeedSequence
    params : SimulatorParams, optional

    Returns
    -------
    recording : Recording
        Streams in their device clocks with ClockOffset measurements, as
        LabRecorder would store them; ``start`` is the recorder time of t = 0.
    cues : list of (onset, duration, name, kind, event)
        Ground truth the annotator does not see: every cue (kind ``cue``, event
        = request number), distractor (``distractor``) and dropout (``dropout``).
    """
    p = params or SimulatorParams()
    rng = np.random.default_rng(seed)
    tr = _timeline(style, trial, rng, p)
    L = _latents(tr, style, rng, p)
    t_base = float(rng.uniform(1000.0, 50000.0))  # the recorder's LSL clock at t = 0
    streams, dropouts = _render(tr, style, L, trial, rng, p, t_base)
    # annotation: earliest cue to latest cue end, with the annotator's jitter
    on, du, st, ins = [], [], [], []
    prev_end = 0.0
    for r in tr.requests:
        j0, j1 = rng.normal(0, p.annotation_jitter_s, 2)
        a = max(r["onset"] + j0, prev_end)
        b = max(r["onset"] + r["D"] + j1, a + 0.5)
        if a > prev_end + 1e-6:
            on.append(prev_end), du.append(a - prev_end), st.append("operating"), ins.append("")
        on.append(a), du.append(b - a), st.append("requesting"), ins.append(r["instrument"])
        prev_end = b
    if tr.duration - prev_end > 1e-3:
        on.append(prev_end), du.append(tr.duration - prev_end), st.append("operating")
        ins.append("")
    # round the boundaries (the table has 4 decimals), so rows still abut exactly
    lo = np.round(np.asarray(on), 4)
    hi = np.round(np.asarray(on) + np.asarray(du), 4)
    events = Events(lo, hi - lo, st, ins)
    cues: list[tuple[float, float, str, str, str]] = []
    for i, r in enumerate(tr.requests):
        for name in CUES:
            if name in r["cues"]:
                a, b, _ = r["cues"][name]
                cues.append((r["onset"] + a, b - a, name, "cue", str(i)))
    cues += [(a, b - a, name, "distractor", "n/a") for name, a, b, _ in tr.distractors]
    cues += [(a, b - a, name, "dropout", "n/a") for name, a, b in dropouts]
    cues.sort(key=lambda c: c[0])
    rec = Recording({s.name: s for s in streams}, events, start=t_base, duration=tr.duration)
    return rec, cues


def _write_cues(path: Path, cues: list[tuple[float, float, str, str, str]]) -> None:
    lines = ["onset\tduration\tname\tkind\tevent"]
    lines += [f"{a:.4f}\t{d:.4f}\t{n}\t{k}\t{e}" for a, d, n, k, e in cues]
    atomic_write_text(path, "\n".join(lines) + "\n", parents=True)


def _run_one(out: Path, style: SubjectStyle, trial: int, seed: np.random.SeedSequence,
             p: SimulatorParams) -> dict:
    rec, cues = simulate_trial(style, trial, seed, p)
    sub = f"sub-{style.subject:02d}"
    path = out / sub / f"{sub}_run-{trial + 1}_recording.xdf"
    write_recording(path, rec, extra_header={"simulated": "true",
                                             "simulator_version": SIMULATOR_VERSION})
    _write_cues(path.with_name(f"{sub}_run-{trial + 1}_cues.tsv"), cues)
    req = rec.events.select("requesting")
    return {"subject": sub, "run": trial + 1, "duration": rec.duration,
            "requests": len(req), "median_request": float(np.median(req.duration))}


def simulate(out: str | os.PathLike, subjects: int = 2, trials: int = 1, seed: int = 0, *,
             params: SimulatorParams | None = None, n_jobs: int = 1, progress: bool = False,
             on_trial: Callable[[dict], None] | None = None, overwrite: bool = False) -> Path:
    """Write a simulated dataset in the layout of :mod:`earlyturn.data.dataset`.

    Parameters
    ----------
    out : path-like
        Dataset directory to create. It is built under a temporary name beside
        it and renamed at the end, so an interrupted run leaves nothing at ``out``.
    subjects, trials : int
        Default 2 x 1 (a few seconds, for tests); the paper's is 12 x 5.
    seed : int
    params : SimulatorParams, optional
    n_jobs : int
        Trials in parallel (joblib processes); the output does not depend on it.
    progress : bool
        A rich progress bar.
    on_trial : callable, optional
        Called with a summary dict after each trial.
    overwrite : bool
        Replace an existing ``out``; default False (an error).

    Returns
    -------
    Path
        ``out``.
    """
    from .dataset import write_description, write_participants

    out = Path(out)
    p = params or SimulatorParams()
    for name, v in (("subjects", subjects), ("trials", trials)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"simulate: {name!r} must be a positive integer, got {v!r}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"simulate: 'out' {out} exists; pass overwrite=True to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        ss = np.random.SeedSequence(seed)
        sub_seeds = ss.spawn(subjects)
        styles, jobs = [], []
        for s in range(subjects):
            style_seed, *trial_seeds = sub_seeds[s].spawn(1 + trials)
            style = draw_subject(s + 1, np.random.default_rng(style_seed), p)
            styles.append(style)
            jobs += [(style, r, trial_seeds[r]) for r in range(trials)]
        summaries = _run_jobs(tmp, jobs, p, n_jobs, progress, on_trial)
        write_participants(tmp / "participants.tsv", [
            {"participant_id": f"sub-{st.subject:02d}", "age": st.age,
             "handedness": "R" if st.right_handed else "L",
             "style": "head-turner" if st.head_turner else "field-looker"} for st in styles])
        write_description(tmp, name="earlyturn simulated operating room", simulated=True,
                          extra={"simulator_version": SIMULATOR_VERSION, "seed": seed,
                                 "parameters_key": p.key(),
                                 "parameters": dataclasses.asdict(p),
                                 "trials": summaries})
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _run_job(shared: tuple[Path, SimulatorParams], job: tuple) -> dict:
    tmp, p = shared
    return _run_one(tmp, *job, p)


def _run_jobs(tmp: Path, jobs: list, p: SimulatorParams, n_jobs: int, progress: bool,
              on_trial: Callable[[dict], None] | None) -> list[dict]:
    from predictors.parallel import run_folds

    return run_folds(_run_job, jobs, n_jobs=n_jobs, shared=(tmp, p), progress=progress,
                     label="simulating trials", transient=True,
                     on_result=None if on_trial is None else lambda _i, res: on_trial(res))
