"""The paper's 50 channels: which sensor, which device stream, which rate, which kind.

This module is the one place that says what a recording of the scrub-nurse
setup contains (Zhou & Wachs, section III-B): three sensors, each delivering one
or more LSL streams at the device's native rate, and the 50 channels that the
20 Hz frame concatenates. It is a specification, not I/O: readers, writers,
the aligner and the simulator all take their stream layout from here.

Channel *kinds* decide how the aligner aggregates the samples that fall into a
20 Hz frame (see :data:`AGGREGATION` and ``docs/data.md``).

Examples
--------
>>> len(CHANNELS), SENSORS
(50, ('myo', 'epoc', 'kinect'))
>>> STREAMS["Myo-EMG"].srate, STREAMS["Myo-EMG"].kinds[0]
(200.0, 'emg')
>>> CHANNELS[:3]
('myo.orientation_x', 'myo.orientation_y', 'myo.orientation_z')
>>> channel_sensors()[CHANNELS.index("kinect.audio")]
'kinect'
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "SENSORS",
    "StreamSpec",
    "STREAMS",
    "STREAM_ORDER",
    "CHANNELS",
    "AGGREGATION",
    "EEG_LABELS",
    "channel_sensors",
    "channel_kinds",
    "channel_streams",
    "sensor_index",
]

#: The three sensors of the paper, in the order of the 50-channel frame.
SENSORS: tuple[str, ...] = ("myo", "epoc", "kinect")

#: Emotiv Epoc electrode sites (10-20 system), in the paper's order.
EEG_LABELS: tuple[str, ...] = (
    "AF3", "F7", "F3", "FC5", "T7", "P7", "O1", "O2", "P8", "T8", "FC6", "F4", "F8", "AF4",
)

#: How the aligner turns the samples of one 20 Hz frame into one value, per kind.
AGGREGATION: dict[str, str] = {
    "emg": "rms",        # EMG is zero-mean; its information is the envelope
    "eeg": "mean",       # boxcar low-pass; 6.4 samples a frame at 128 Hz
    "motion": "mean",    # accelerations, angular rates, positions, lean angles
    "angle": "circmean", # Euler angles in degrees: mean on the circle (yaw wraps at 180)
    "audio": "max",      # an amplitude envelope: a frame is as loud as its peak
    "slow": "last",      # sub-20 Hz channels: sample and hold the latest value
}


@dataclass(frozen=True)
class StreamSpec:
    """One LSL stream of one sensor, as LabRecorder records it.

    Parameters
    ----------
    name : str
        The stream's name in the XDF stream header (e.g. ``"Myo-EMG"``).
    sensor : str
        One of :data:`SENSORS`.
    type : str
        The LSL content type (``"EMG"``, ``"EEG"``, ``"MoCap"``, ...).
    srate : float
        Nominal sampling rate in Hz (native rate of the device stream).
    labels : tuple of str
        Channel labels in the stream header, in stream order. The frame channel
        name is ``f"{sensor}.{label}"``.
    kinds : tuple of str
        Aggregation kind of each channel, keys of :data:`AGGREGATION`.
    units : str or tuple of str
        Physical unit of every channel, or one per channel.
    max_gap : float
        For ``kind == "slow"``: the longest time in seconds a held value stays
        valid; a frame farther than this from the last sample is a dropout.
    """

    name: str
    sensor: str
    type: str
    srate: float
    labels: tuple[str, ...]
    kinds: tuple[str, ...]
    units: str | tuple[str, ...]
    max_gap: float = 0.0

    def __post_init__(self) -> None:
        if len(self.kinds) != len(self.labels):
            raise ValueError(f"StreamSpec {self.name!r}: 'kinds' must have one entry per "
                             f"label ({len(self.labels)}), got {len(self.kinds)}")
        if not isinstance(self.units, str) and len(self.units) != len(self.labels):
            raise ValueError(f"StreamSpec {self.name!r}: 'units' must be one string or one "
                             f"per label ({len(self.labels)}), got {len(self.units)}")
        bad = [k for k in self.kinds if k not in AGGREGATION]
        if bad:
            raise ValueError(f"StreamSpec {self.name!r}: unknown kinds {bad}; "
                             f"expected keys of AGGREGATION {tuple(AGGREGATION)}")

    @property
    def channel_units(self) -> tuple[str, ...]:
        """Unit of each channel, shape (C,)."""
        if isinstance(self.units, str):
            return (self.units,) * len(self.labels)
        return tuple(self.units)

    @property
    def channels(self) -> tuple[str, ...]:
        """Frame channel names of this stream, ``sensor.label``."""
        return tuple(f"{self.sensor}.{lab}" for lab in self.labels)

    @property
    def channel_count(self) -> int:
        """Number of channels of the stream."""
        return len(self.labels)


_XYZ = ("x", "y", "z")

#: Stream order of a recording: every channel of the frame comes from exactly one of these.
STREAM_ORDER: tuple[str, ...] = (
    "Myo-IMU", "Myo-EMG",
    "Epoc-EEG", "Epoc-Gyro", "Epoc-Affective",
    "Kinect-Face", "Kinect-Body", "Kinect-Audio",
)

STREAMS: dict[str, StreamSpec] = {
    s.name: s
    for s in (
        # Myo armband on the dominant forearm: one BLE link, IMU at 50 Hz, EMG at 200 Hz.
        StreamSpec("Myo-IMU", "myo", "MoCap", 50.0,
                   tuple(f"orientation_{a}" for a in _XYZ)
                   + tuple(f"acceleration_{a}" for a in _XYZ)
                   + tuple(f"gyroscope_{a}" for a in _XYZ),
                   ("angle",) * 3 + ("motion",) * 6, ("deg",) * 3 + ("g",) * 3 + ("deg/s",) * 3),
        StreamSpec("Myo-EMG", "myo", "EMG", 200.0,
                   tuple(f"emg_{i}" for i in range(1, 9)), ("emg",) * 8, "a.u. (int8)"),
        # Emotiv Epoc headset: EEG and head gyro at 128 Hz, affective suite at 2 Hz.
        StreamSpec("Epoc-EEG", "epoc", "EEG", 128.0, EEG_LABELS, ("eeg",) * 14, "uV"),
        StreamSpec("Epoc-Gyro", "epoc", "Gyroscope", 128.0, ("gyro_x", "gyro_y"), ("motion",) * 2,
                   "deg/s"),
        StreamSpec("Epoc-Affective", "epoc", "Affective", 2.0,
                   ("engagement", "frustration", "meditation", "excitement", "valence"),
                   ("slow",) * 5, "score [0, 1]", max_gap=1.25),
        # Kinect v2: face, body and audio trackers, all at the 30 Hz frame rate.
        StreamSpec("Kinect-Face", "kinect", "FaceOrientation", 30.0,
                   ("face_roll", "face_pitch", "face_yaw"), ("angle",) * 3, "deg"),
        StreamSpec("Kinect-Body", "kinect", "MoCap", 30.0,
                   ("lean_x", "lean_y",
                    "left_hand_x", "left_hand_y", "left_hand_z",
                    "right_hand_x", "right_hand_y", "right_hand_z"), ("motion",) * 8,
                   ("deg",) * 2 + ("m",) * 6),
        StreamSpec("Kinect-Audio", "kinect", "Audio", 30.0, ("audio",), ("audio",),
                   "amplitude [0, 1]"),
    )
}

#: The 50 frame channels, in frame order (sensor-major, then stream order).
CHANNELS: tuple[str, ...] = tuple(c for name in STREAM_ORDER for c in STREAMS[name].channels)


def channel_sensors(channels: tuple[str, ...] = CHANNELS) -> tuple[str, ...]:
    """Sensor of each channel (the part of its name before the first dot).

    Parameters
    ----------
    channels : tuple of str, shape (C,)

    Returns
    -------
    tuple of str, shape (C,)
    """
    return tuple(c.split(".", 1)[0] for c in channels)


def channel_streams() -> tuple[str, ...]:
    """Stream name of each of the 50 channels, shape (50,)."""
    return tuple(name for name in STREAM_ORDER for _ in STREAMS[name].labels)


def channel_kinds() -> tuple[str, ...]:
    """Aggregation kind of each of the 50 channels, shape (50,)."""
    return tuple(k for name in STREAM_ORDER for k in STREAMS[name].kinds)


def sensor_index(sensor: str) -> int:
    """Position of ``sensor`` in :data:`SENSORS` (the dropout-mask column).

    Raises
    ------
    KeyError
        When ``sensor`` is not one of :data:`SENSORS`.
    """
    try:
        return SENSORS.index(sensor)
    except ValueError:
        raise KeyError(f"sensor_index: 'sensor' must be one of {SENSORS}, got {sensor!r}") from None


if len(CHANNELS) != 50:  # pragma: no cover - a spec error, caught at import
    raise RuntimeError(f"earlyturn.data.channels: expected 50 channels, built {len(CHANNELS)}")
