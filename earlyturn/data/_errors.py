"""Errors raised by :mod:`earlyturn.data`, one place, hierarchy here.

Each names the file and the item (stream, channel, event row, key) that is
wrong, and subclasses :class:`~earlyturn.errors.EarlyturnError` (the base of
every application error, a :class:`ValueError`) so that ``except ValueError``
keeps working::

    DataError(EarlyturnError)        base; .path and .item
    ├── XDFError                     corrupt or truncated XDF, bad stream header
    ├── RecordingError               missing stream or channel, wrong channel count
    ├── EventsError                  events outside the recording, overlapping, unknown state
    ├── DatasetError                 dataset layout, dataset_description.json, participants.tsv
    └── RecordingsError              framed recordings (the recordings .npz): keys, shapes,
                                     events outside their recording, overlapping, unknown labels
"""

from __future__ import annotations

import os

from earlyturn.errors import EarlyturnError

__all__ = ["DataError", "XDFError", "RecordingError", "EventsError", "DatasetError",
           "RecordingsError"]


class DataError(EarlyturnError):
    """A file of recordings or a dataset is not what it must be.

    Parameters
    ----------
    path : str or os.PathLike or None
        The file (or directory) at fault.
    item : str
        What in it is at fault: a stream, a channel, an events row, a key.
    message : str
        What was expected and what came.
    """

    def __init__(self, path: str | os.PathLike | None, item: str, message: str) -> None:
        self.path = None if path is None else os.fspath(path)
        self.item = item
        where = f"{self.path}: " if self.path is not None else ""
        super().__init__(f"{where}{item}: {message}")


class XDFError(DataError):
    """An XDF file that cannot be read: bad magic, truncated or corrupt chunk, bad header."""


class RecordingError(DataError):
    """A recording that lacks a stream or channel the 50-channel frame needs, or has extra."""


class EventsError(DataError):
    """An events table that does not describe the recording: bad rows, overlaps, outside."""


class DatasetError(DataError):
    """A dataset directory that does not follow the documented layout."""


class RecordingsError(DataError):
    """Framed recordings (a recordings ``.npz`` or the arrays of one) that break the format:
    a missing or malformed key, an event outside its recording, overlapping events, an
    unknown label (see :mod:`earlyturn.data.recordings_npz`)."""
