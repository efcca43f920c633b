"""The operating room as data: recordings, datasets, 20 Hz frames, segments, the simulator.

=========================  ==========================================================
module                     what it holds
=========================  ==========================================================
``channels``               the 50-channel spec: sensors, device streams, rates, kinds
``xdf``                    XDF writer of our own; strict reader over :mod:`pyxdf`
``recordings``             :class:`Recording` (streams + events), ``*_events.tsv``
``framing``                :class:`FrameAligner` (incremental) and :func:`align` (batch)
``dataset``                BIDS-like layout, ``dataset_description.json``
``cache``                  the default simulated dataset and its segments, cached
``segment``                the paper's {X_i, y_i} segments from a dataset
``recordings_npz``         framed whole recordings + events (the recordings ``.npz``)
``simulator``              the generative model of ``docs/simulator.md``
=========================  ==========================================================

Names are loaded lazily, so ``import earlyturn.data`` stays cheap.

>>> from earlyturn.data import CHANNELS, SENSORS
>>> len(CHANNELS), SENSORS
(50, ('myo', 'epoc', 'kinect'))
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CHANNELS": "channels", "SENSORS": "channels", "STREAMS": "channels",
    "STREAM_ORDER": "channels", "StreamSpec": "channels", "AGGREGATION": "channels",
    "DataError": "_errors", "XDFError": "_errors", "RecordingError": "_errors",
    "EventsError": "_errors", "DatasetError": "_errors", "RecordingsError": "_errors",
    "XDFStream": "xdf", "XDFFile": "xdf", "write_xdf": "xdf", "read_xdf": "xdf",
    "Events": "recordings", "Recording": "recordings", "read_recording": "recordings",
    "write_recording": "recordings", "read_events": "recordings", "write_events": "recordings",
    "FrameAligner": "framing", "Aligned": "framing", "align": "framing",
    "Dataset": "dataset", "open_dataset": "dataset", "default_dataset": "cache",
    "default_segments": "cache", "cache_dir": "cache",
    "segment_dataset": "segment", "segment_arrays": "segment",
    "simulate": "simulator", "SimulatorParams": "simulator",
    "FramedRecordings": "recordings_npz", "load_recordings": "recordings_npz",
    "save_recordings": "recordings_npz", "recordings_from_dataset": "recordings_npz",
    "open_recordings": "recordings_npz", "cut_segments": "recordings_npz",
    "toy_recordings": "recordings_npz",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    try:
        mod = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'earlyturn.data' has no attribute {name!r}") from None
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)


def __dir__() -> list[str]:
    return __all__
