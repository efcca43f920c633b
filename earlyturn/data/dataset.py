"""Datasets of recordings, laid out after BIDS.

::

    DATASET/
      dataset_description.json        name, sensors, channels, streams, "simulated"
      participants.tsv                participant_id (sub-XX) and any other columns
      sub-01/
        sub-01_run-1_recording.xdf    one XDF file a trial (LabRecorder output)
        sub-01_run-1_events.tsv       onset, duration, state, instrument
        sub-01_run-1_cues.tsv         simulated data only: the ground-truth cues
      sub-02/ ...

See ``docs/data.md`` for how a lab puts its own recordings in this layout.
The cached default dataset is :mod:`earlyturn.data.cache`'s (this module
knows nothing of the simulator or the segmenter, which both read it).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from evidence.files import atomic_write_text

from ._errors import DatasetError
from .channels import CHANNELS, SENSORS, STREAM_ORDER, STREAMS, channel_sensors
from .recordings import Recording, events_path_for, read_recording

__all__ = ["Dataset", "RecordingEntry", "open_dataset", "write_description", "write_participants"]

_REC = re.compile(r"^(sub-[A-Za-z0-9]+)_run-(\d+)_recording\.xdf$")


def write_description(root: str | os.PathLike, *, name: str, simulated: bool,
                      extra: Mapping[str, object] | None = None) -> Path:
    """Write ``dataset_description.json`` (name, sensors, channels, streams, simulated)."""
    root = Path(root)
    desc = {
        "Name": name,
        "BIDSVersion": "1.8.0",
        "DatasetType": "raw",
        "simulated": bool(simulated),
        "frame_rate": 20.0,
        "sensors": list(SENSORS),
        "channels": list(CHANNELS),
        "channel_sensors": list(channel_sensors()),
        "streams": {n: {"sensor": STREAMS[n].sensor, "type": STREAMS[n].type,
                        "srate": STREAMS[n].srate, "labels": list(STREAMS[n].labels),
                        "kinds": list(STREAMS[n].kinds),
                        "units": list(STREAMS[n].channel_units)}
                    for n in STREAM_ORDER},
    }
    desc.update(dict(extra or {}))
    path = root / "dataset_description.json"
    atomic_write_text(path, json.dumps(desc, indent=2) + "\n", parents=True)
    return path


def write_participants(path: str | os.PathLike, rows: Sequence[Mapping[str, object]]) -> Path:
    """Write ``participants.tsv``; every row needs ``participant_id``."""
    path = Path(path)
    cols: list[str] = []
    for r in rows:
        if "participant_id" not in r:
            raise DatasetError(path, "participant_id", f"every row needs it, got {dict(r)}")
        cols += [c for c in r if c not in cols]
    buf = io.StringIO()
    buf.write("\t".join(cols) + "\n")
    for r in rows:
        buf.write("\t".join(str(r.get(c, "n/a")) for c in cols) + "\n")
    atomic_write_text(path, buf.getvalue(), parents=True)
    return path


@dataclass(frozen=True)
class RecordingEntry:
    """One recording of a dataset: who, which run, where."""

    subject: str
    run: int
    path: Path

    @property
    def events_path(self) -> Path:
        """The events table beside it."""
        return events_path_for(self.path)


class Dataset:
    """A dataset directory in the documented layout.

    Parameters
    ----------
    root : path-like

    Raises
    ------
    DatasetError
        No ``dataset_description.json`` (or not JSON), no ``participants.tsv``,
        a subject folder not in ``participants.tsv``, a recording without events.

    Attributes
    ----------
    description : dict
    participants : list of dict
    recordings : tuple of RecordingEntry
        Sorted by subject and run.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(self.root, "directory", "not a directory")
        dpath = self.root / "dataset_description.json"
        try:
            self.description = json.loads(dpath.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise DatasetError(dpath, "file", "missing; every dataset needs one") from None
        except json.JSONDecodeError as e:
            raise DatasetError(dpath, "file", f"not valid JSON: {e}") from None
        except UnicodeDecodeError as e:
            raise DatasetError(dpath, "file", f"not UTF-8 text (byte {e.start}: {e.reason})") \
                from None
        except OSError as e:
            raise DatasetError(dpath, "file", f"cannot be read: {e.strerror}") from None
        if not isinstance(self.description, dict) or "Name" not in self.description:
            raise DatasetError(dpath, "Name", "dataset_description.json must be an object "
                               "with a 'Name'")
        ppath = self.root / "participants.tsv"
        try:
            reader = csv.DictReader(io.StringIO(ppath.read_text(encoding="utf-8")),
                                    delimiter="\t")
            rows = list(reader)
        except FileNotFoundError:
            raise DatasetError(ppath, "file", "missing; every dataset needs one") from None
        except UnicodeDecodeError as e:
            raise DatasetError(ppath, "file", f"not UTF-8 text (byte {e.start}: {e.reason})") \
                from None
        except OSError as e:
            raise DatasetError(ppath, "file", f"cannot be read: {e.strerror}") from None
        except csv.Error as e:  # a field over csv's size limit, a broken quote
            raise DatasetError(ppath, f"line {reader.line_num}", f"not a tab-separated table: "
                               f"{e}") from None
        if rows and "participant_id" not in rows[0]:
            raise DatasetError(ppath, "participant_id", f"missing column; got {list(rows[0])}")
        self.participants = rows
        known = {r["participant_id"] for r in rows}
        entries = []
        for sub in sorted(self.root.glob("sub-*")):
            if not sub.is_dir():
                continue
            if sub.name not in known:
                raise DatasetError(ppath, sub.name, "has a folder but is not in participants.tsv")
            for f in sorted(sub.glob("*_recording.xdf")):
                m = _REC.match(f.name)
                if not m or m.group(1) != sub.name:
                    raise DatasetError(f, "file name", f"expected '{sub.name}_run-N_recording.xdf'")
                if not events_path_for(f).exists():
                    raise DatasetError(events_path_for(f), "file", f"missing: {f.name} has no "
                                       "events table")
                entries.append(RecordingEntry(sub.name, int(m.group(2)), f))
        self.recordings = tuple(sorted(entries, key=lambda e: (e.subject, e.run)))

    @property
    def simulated(self) -> bool:
        """Whether ``dataset_description.json`` says ``"simulated": true``."""
        return bool(self.description.get("simulated", False))

    @property
    def subjects(self) -> tuple[str, ...]:
        """Subjects that have recordings."""
        return tuple(dict.fromkeys(e.subject for e in self.recordings))

    def __len__(self) -> int:
        return len(self.recordings)

    def __iter__(self) -> Iterator[RecordingEntry]:
        return iter(self.recordings)

    def __repr__(self) -> str:
        sim = ", simulated" if self.simulated else ""
        return (f"Dataset({str(self.root)!r}, subjects={len(self.subjects)}, "
                f"recordings={len(self)}{sim})")

    def read(self, entry: RecordingEntry) -> Recording:
        """Read one recording (:func:`~earlyturn.data.recordings.read_recording`)."""
        return read_recording(entry.path)


def open_dataset(root: str | os.PathLike) -> Dataset:
    """Open a dataset directory (see :class:`Dataset`)."""
    return Dataset(root)
