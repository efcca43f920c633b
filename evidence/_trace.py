"""The result of a fusion run, :class:`Trace`, and its files.

A :class:`Trace` holds, per frame of a run (batch ``(*lead, T)``), the fused
mass, the conflict K, each source's own mass, which sources were present and
the decision; it answers belief and plausibility queries and writes and reads
itself as ``.npz`` or ``.csv`` (the format is in ``docs/fusion.md``).

This module holds results; computing them is :mod:`evidence.fusion`, which
re-exports :class:`Trace` (``evidence.Trace``, ``evidence.fusion.Trace``).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from evidence._frame import Frame
from evidence._mass import Mass
from evidence._sparse import SparseMass
from evidence.decision import _resolve_method, decide

if TYPE_CHECKING:  # pragma: no cover
    from evidence.fusion import FrameResult

__all__ = ["Trace"]

_FORMAT = "earlyturn-trace/1"


def _wrap(frame: Frame, values: np.ndarray) -> Mass:
    return Mass(frame, values, validate=False)


def _vacuous_values(shape: tuple[int, ...], size: int) -> np.ndarray:
    out = np.zeros(shape + (size,))
    out[..., -1] = 1.0
    return out


class _Sources(Mapping):
    """Each source's own mass in a :class:`Trace`, the recursion's built on first access.

    The undiscounted recursion's own mass is the fused mass of the frame
    before (``initial``, or vacuous, at frame 0), vacuous where the recursion
    was dropped: derivable from the trace, so the batch run does not write it
    unless it is read. Iterates in fusion order; pickles as plain arrays.
    """

    def __init__(self, frame: Frame, ready: Mapping[str, Mass], order: Sequence[str],
                 previous: tuple[str, np.ndarray, np.ndarray, np.ndarray | None] | None = None) -> None:
        self._frame = frame
        self._ready = dict(ready)
        self._order = tuple(order)
        self._previous = previous  # (name, fused values, dropped mask (*lead, T), initial values or None)

    def __getitem__(self, name: str) -> Mass:
        if name not in self._ready and self._previous is not None and name == self._previous[0]:
            _, fused, dropped, initial = self._previous
            prev = np.empty(fused.shape)
            prev[..., 0, :] = _vacuous_values((), fused.shape[-1]) if initial is None else initial
            prev[..., 1:, :] = fused[..., :-1, :]
            if dropped.any():
                prev[dropped] = _vacuous_values((), fused.shape[-1])
            self._ready[name] = _wrap(self._frame, prev)
            self._previous = None
        return self._ready[name]

    def __iter__(self) -> Any:
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)

    def __repr__(self) -> str:
        return "{" + ", ".join(f"{k!r}: {self[k]!r}" for k in self._order) + "}"


class Trace:
    """Per-frame results of a fusion run: batch ``(*lead, T)`` everywhere.

    Parameters
    ----------
    frame : Frame
    source_names : sequence of str
        In fusion order (the last axis of ``present``).
    fused : Mass or SparseMass
        Batch ``(*lead, T)`` (sparse when the fusion ran on sparse masses).
    conflict : ndarray, ``(*lead, T)``
        K of the conjunctive combination of every (discounted) source mass at
        that frame, in [0, 1] (0 when every source is dropped).
    sources : mapping of str to Mass
        Each source's own mass, batch ``(*lead, T)``, vacuous where dropped.
        (:meth:`Fusion.run` passes a mapping that builds the undiscounted
        recursion's mass, the fused mass one frame back, when it is first read.)
    present : ndarray of bool, ``(*lead, T, n_sources)``
        False where the source was dropped (by dropout or padding). (A trace
        from :meth:`Fusion.run` negates its dropout mask when first read.)
    decision : ndarray of int, ``(*lead, T)``, or None
        Index (into ``frame``) of the hypothesis chosen from the fused mass by
        ``decision_method`` (:func:`evidence.decide`: -1 where the fused mass
        is vacuous, ties to the first hypothesis). None: derived from
        ``fused`` on first access (and kept).
    conflict_threshold : float
        ``high_conflict = conflict > conflict_threshold``.
    decision_method : {"pignistic", "belief", "plausibility", "interval"}
        A method of :func:`evidence.decide` (``"bel"``, ``"pl"``: deprecated, they warn).
    lengths : ndarray of int, ``lead``, optional
        Segment lengths, when the run had them.

    Examples
    --------
    >>> import numpy as np, evidence as ev
    >>> f = ev.Frame(["operating", "requesting"])
    >>> a = ev.ConstantSource("a", f, {"requesting": 0.6, ("operating", "requesting"): 0.4})
    >>> b = ev.ConstantSource("b", f, {"operating": 0.5, ("operating", "requesting"): 0.5})
    >>> trace = ev.Fusion(f, [a, b]).run({}, n_frames=3)
    >>> np.round(trace.belief("requesting"), 4).tolist(), np.round(trace.conflict, 4).tolist()
    ([0.4286, 0.4286, 0.4286], [0.3, 0.3, 0.3])
    """

    def __init__(self, frame: Frame, source_names: Sequence[str], fused: Mass, conflict: np.ndarray,
                 sources: Mapping[str, Mass], present: np.ndarray, decision: np.ndarray | None,
                 conflict_threshold: float, decision_method: str = "pignistic",
                 lengths: np.ndarray | None = None) -> None:
        self.frame = frame
        self.source_names = tuple(source_names)
        self.fused = fused
        self.conflict = np.asarray(conflict, dtype=float)
        self.sources = sources if isinstance(sources, _Sources) else dict(sources)
        # None: the negation of ``_dropped`` (set by Fusion.run), computed on first access
        self._present = None if present is None else np.asarray(present, dtype=bool)
        self._dropped: np.ndarray | None = None
        self._decision = None if decision is None else np.asarray(decision, dtype=np.int64)
        self.conflict_threshold = float(conflict_threshold)
        self.decision_method = _resolve_method(decision_method, "Trace", "decision_method")
        self.lengths = None if lengths is None else np.asarray(lengths)

    @property
    def present(self) -> np.ndarray:
        """Bool ``(*lead, T, n_sources)``: False where the source was dropped (by dropout or padding)."""
        if self._present is None:
            self._present = ~self._dropped
        return self._present

    @classmethod
    def _of_run(cls, dropped: np.ndarray, *args: Any) -> Trace:
        """A trace whose ``present`` is ``~dropped``, computed when first read."""
        trace = cls(*args)
        trace._dropped = dropped
        return trace

    @property
    def decision(self) -> np.ndarray:
        """Int ``(*lead, T)``: :func:`evidence.decide` of the fused mass by ``decision_method`` (-1: vacuous)."""
        if self._decision is None:
            self._decision = decide(self.fused, self.decision_method)
        return self._decision

    # -- queries ---------------------------------------------------------------
    @property
    def batch_shape(self) -> tuple[int, ...]:
        """``(*lead, T)``."""
        return self.fused.batch_shape

    def __len__(self) -> int:
        return self.fused.batch_shape[-1]

    @property
    def high_conflict(self) -> np.ndarray:
        """Bool ``(*lead, T)``: conflict above the threshold, the first sign of a faulty sensor."""
        return self.conflict > self.conflict_threshold

    def belief(self, subset: Any = None) -> np.ndarray:
        """Belief of the fused mass: ``(*lead, T)`` for ``subset``, ``(*lead, T, n)`` for every hypothesis."""
        if subset is None:
            return np.stack([self.fused.belief(h) for h in self.frame], axis=-1)
        return np.asarray(self.fused.belief(subset))

    def plausibility(self, subset: Any = None) -> np.ndarray:
        """Plausibility of the fused mass (shapes as :meth:`belief`)."""
        if subset is None:
            return np.stack([self.fused.plausibility(h) for h in self.frame], axis=-1)
        return np.asarray(self.fused.plausibility(subset))

    def __repr__(self) -> str:
        hc = int(np.count_nonzero(self.high_conflict))
        return (f"Trace(batch_shape={self.batch_shape}, frame={self.frame!r}, sources={list(self.source_names)!r}, "
                f"mean K={float(np.mean(self.conflict)) if self.conflict.size else 0.0:.3f}, "
                f"high-conflict frames={hc})")

    def allclose(self, other: Trace, *, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """Same sources, presence, decisions, and masses and conflict equal within tolerance.

        Sparse and dense masses compare by the mass of every subset
        (:meth:`SparseMass.allclose <evidence.SparseMass.allclose>`).
        """
        def close(a: Mass | SparseMass, b: Mass | SparseMass) -> bool:
            if isinstance(a, SparseMass):
                return a.allclose(b, rtol=rtol, atol=atol)
            if isinstance(b, SparseMass):
                return b.allclose(a, rtol=rtol, atol=atol)
            return bool(np.allclose(a.values, b.values, rtol=rtol, atol=atol))

        return (self.frame == other.frame and self.source_names == other.source_names
                and self.batch_shape == other.batch_shape
                and bool(np.array_equal(self.present, other.present))
                and close(self.fused, other.fused)
                and np.allclose(self.conflict, other.conflict, rtol=rtol, atol=atol)
                and all(close(self.sources[s], other.sources[s]) for s in self.source_names))

    # -- files -----------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        return {"format": _FORMAT, "hypotheses": list(self.frame), "sources": list(self.source_names),
                "lead_shape": list(self.batch_shape[:-1]), "n_frames": len(self),
                "conflict_threshold": self.conflict_threshold, "decision_method": self.decision_method,
                "lengths": None if self.lengths is None else np.asarray(self.lengths).tolist()}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the trace to ``path``: ``.npz`` or ``.csv`` by suffix (see ``docs/fusion.md``).

        The file is written to a temporary name in the same folder and renamed,
        so a crash leaves no partial file. Returns the path.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".npz", ".csv"):
            raise ValueError(f"The 'path' parameter of Trace.save must end in .npz or .csv. Got {str(path)!r}.")
        if suffix == ".csv" and self._is_sparse():
            raise ValueError(
                f"Trace.save: this trace holds sparse masses (evidence.SparseMass, a frame of {len(self.frame)} "
                "hypotheses), and the CSV has one column per subset of the frame; save it as .npz, which "
                f"stores each mass's focal sets and values. Got {str(path)!r}.")
        from evidence.files import atomic_write

        if suffix == ".npz":
            return atomic_write(path, self._write_npz)
        return atomic_write(path, lambda fh: fh.write(self._csv_text().encode("utf-8")))

    def _is_sparse(self) -> bool:
        return isinstance(self.fused, SparseMass) or any(
            isinstance(m, SparseMass) for m in self.sources.values())

    def _write_npz(self, fh: Any) -> None:
        arrays: dict[str, np.ndarray] = {
            "meta": np.array(json.dumps(self._meta())),
            "conflict": self.conflict,
            "present": self.present,
            "decision": self.decision,
        }
        # a sparse mass is its focal sets (uint64 bitmasks) beside its values
        for key, m in [("fused", self.fused)] + [(f"source_{i}", self.sources[s])
                                                 for i, s in enumerate(self.source_names)]:
            arrays[key] = m.values
            if isinstance(m, SparseMass):
                arrays[f"{key}_focal"] = m.focal
        np.savez(fh, **arrays)

    def _columns(self) -> list[str]:
        lead = self.batch_shape[:-1]
        subsets = [self.frame.format(a) for a in range(self.frame.size)]
        cols = [f"i{k}" for k in range(len(lead))] + ["t"]
        cols += [f"present:{s}" for s in self.source_names]
        cols += ["conflict", "high_conflict", "decision"]
        cols += [f"fused:{a}" for a in subsets]
        for s in self.source_names:
            cols += [f"{s}:{a}" for a in subsets]
        return cols

    def _csv_text(self) -> str:
        buf = io.StringIO()
        buf.write("# " + json.dumps(self._meta(), ensure_ascii=False) + "\n")
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self._columns())
        lead = self.batch_shape[:-1]
        T = len(self)
        flat = lambda a, k: a.reshape((-1, k))  # noqa: E731 - local reshaper
        B = int(np.prod(lead, dtype=int))
        fused = flat(self.fused.values, self.frame.size)
        own = [flat(self.sources[s].values, self.frame.size) for s in self.source_names]
        present = self.present.reshape((-1, len(self.source_names)))
        conflict, hc, dec = self.conflict.reshape(-1), self.high_conflict.reshape(-1), self.decision.reshape(-1)
        r = lambda x: format(float(x), ".17g")  # noqa: E731 - exact float round trip
        for b in range(B):
            idx = list(np.unravel_index(b, lead)) if lead else []
            for t in range(T):
                row = b * T + t
                cells = [str(int(i)) for i in idx] + [str(t)]
                cells += [str(int(p)) for p in present[row]]
                cells += [r(conflict[row]), str(int(hc[row])), str(int(dec[row]))]
                cells += [r(v) for v in fused[row]]
                for o in own:
                    cells += [r(v) for v in o[row]]
                w.writerow(cells)
        return buf.getvalue()

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Trace:
        """Read a trace written by :meth:`save` (``.npz`` without pickle, or ``.csv``)."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                cls._check_meta(meta, path)
                frame = Frame(meta["hypotheses"])
                names = meta["sources"]

                def mass(key: str) -> Mass | SparseMass:
                    if f"{key}_focal" in z.files:
                        return SparseMass(frame, z[f"{key}_focal"], z[key])
                    return Mass(frame, z[key])

                sources = {s: mass(f"source_{i}") for i, s in enumerate(names)}
                return cls(frame, names, mass("fused"), z["conflict"], sources, z["present"],
                           z["decision"], meta["conflict_threshold"], meta["decision_method"],
                           None if meta["lengths"] is None else np.asarray(meta["lengths"]))
        if suffix == ".csv":
            return cls._load_csv(path)
        raise ValueError(f"The 'path' parameter of Trace.load must end in .npz or .csv. Got {str(path)!r}.")

    @staticmethod
    def _check_meta(meta: Any, path: Path) -> None:
        if not isinstance(meta, dict) or meta.get("format") != _FORMAT:
            raise ValueError(f"{str(path)!r} is not an earlyturn trace file (expected format {_FORMAT!r}, "
                             f"got {meta.get('format') if isinstance(meta, dict) else meta!r}).")

    @classmethod
    def _load_csv(cls, path: Path) -> Trace:
        text = path.read_text(encoding="utf-8")
        first, _, body = text.partition("\n")
        if not first.startswith("# "):
            raise ValueError(f"{str(path)!r} is not an earlyturn trace CSV: the first line must be '# {{meta}}'.")
        meta = json.loads(first[2:])
        cls._check_meta(meta, path)
        frame = Frame(meta["hypotheses"])
        names = meta["sources"]
        lead = tuple(meta["lead_shape"])
        T = int(meta["n_frames"])
        rows = list(csv.reader(io.StringIO(body)))
        header, data = rows[0], rows[1:]
        probe = cls(frame, names, Mass.vacuous(frame, lead + (T,)), np.zeros(lead + (T,)),
                    {s: Mass.vacuous(frame, lead + (T,)) for s in names},
                    np.ones(lead + (T, len(names)), bool), np.zeros(lead + (T,), np.int64),
                    meta["conflict_threshold"])
        if header != probe._columns():
            raise ValueError(f"{str(path)!r}: the CSV columns do not match its metadata; expected "
                             f"{probe._columns()!r}, got {header!r}.")
        B = int(np.prod(lead, dtype=int))
        if len(data) != B * T:
            raise ValueError(f"{str(path)!r}: expected {B * T} rows for batch {lead + (T,)}, got {len(data)}.")
        k, n, size = len(lead) + 1, len(names), frame.size
        arr = np.array([[float(c) for c in row[k:]] for row in data]).reshape((B * T, -1))
        present = arr[:, :n].astype(bool)
        conflict, dec = arr[:, n], arr[:, n + 2].astype(np.int64)
        off = n + 3
        fused = arr[:, off:off + size]
        own = {s: arr[:, off + size * (i + 1): off + size * (i + 2)] for i, s in enumerate(names)}
        shp = lead + (T,)
        return cls(frame, names, Mass(frame, fused.reshape(shp + (size,))), conflict.reshape(shp),
                   {s: Mass(frame, v.reshape(shp + (size,))) for s, v in own.items()},
                   present.reshape(shp + (n,)), dec.reshape(shp), meta["conflict_threshold"],
                   meta["decision_method"], None if meta["lengths"] is None else np.asarray(meta["lengths"]))

    @classmethod
    def from_frames(cls, results: Sequence[FrameResult], frame: Frame, source_names: Sequence[str],
                    conflict_threshold: float, decision_method: str = "pignistic",
                    lengths: np.ndarray | None = None) -> Trace:
        """Stack the :class:`FrameResult` of consecutive :meth:`Fusion.step` calls into a trace."""
        if not results:
            raise ValueError("Trace.from_frames needs at least one FrameResult. Got none.")
        ax = results[0].fused.ndim  # the new time axis goes after the lead axes
        if isinstance(results[0].fused, SparseMass):    # the sparse engine's frames
            fused = SparseMass.stack([r.fused for r in results], axis=ax)
            sources = {s: SparseMass.stack([r._own[s] for r in results], axis=ax) for s in source_names}
        else:
            fused = Mass.stack([r.fused for r in results], axis=ax)
            sources = {s: _wrap(frame, np.stack([r._own[s] for r in results], axis=ax)) for s in source_names}
        return cls(frame, source_names, fused, np.stack([r.conflict for r in results], axis=ax), sources,
                   np.stack([r.present for r in results], axis=ax),
                   np.stack([r.decision for r in results], axis=ax), conflict_threshold,
                   decision_method, lengths)
