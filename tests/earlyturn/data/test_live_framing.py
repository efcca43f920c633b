"""The aligner's column-group aggregation equals a one-column-at-a-time reference, bit for bit.

(All but the circular mean: see the comment in the test.)

The live path (issue 7) frames with :class:`earlyturn.data.framing.FrameAligner`,
which aggregates all the columns of one rule at once (``np.<ufunc>.at``). This
checks it against the plain per-column definition (``np.bincount`` with weights,
``np.maximum.at`` per column), on chunks pushed in any order, with NaN values,
late samples and several frames per pop.
"""

from __future__ import annotations

import numpy as np
import pytest

from earlyturn.data.channels import AGGREGATION, STREAM_ORDER, STREAMS
from earlyturn.data.framing import FrameAligner


def _reference(ts: np.ndarray, vals: np.ndarray, kinds: tuple[str, ...], start: float,
               rate: float, k0: int, k1: int) -> np.ndarray:
    """Per column, the frames [k0, k1) of one stream's non-"last" channels (NaN elsewhere)."""
    k = k1 - k0
    fr = np.floor((ts - start) * rate).astype(np.int64)
    sel = (fr >= k0) & (fr < k1)
    fr, vals = fr[sel] - k0, vals[sel]
    count = np.bincount(fr, minlength=k).astype(np.float64)
    out = np.full((k, len(kinds)), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        for j, kind in enumerate(kinds):
            rule, x = AGGREGATION[kind], vals[:, j]
            if rule == "mean":
                r = np.bincount(fr, weights=x, minlength=k) / count
            elif rule == "rms":
                r = np.sqrt(np.bincount(fr, weights=x * x, minlength=k) / count)
            elif rule == "circmean":
                rad = np.deg2rad(x)
                r = np.rad2deg(np.arctan2(np.bincount(fr, np.sin(rad), minlength=k),
                                          np.bincount(fr, np.cos(rad), minlength=k)))
            elif rule == "max":
                r = np.full(k, -np.inf)
                np.maximum.at(r, fr, x)
            else:  # "last" is the hold rule, checked by tests/earlyturn/data/test_align.py
                continue
            out[:, j] = np.where(count > 0, r, np.nan)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_group_aggregation_equals_the_per_column_definition_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    start, rate = 0.3, 20.0
    al = FrameAligner(start)
    pending = {n: ([], []) for n in STREAM_ORDER}
    t, k0 = start, 0
    checked = 0
    for _ in range(25):
        for n in STREAM_ORDER:
            spec = STREAMS[n]
            m = int(rng.integers(0, 10))
            ts = t + rng.uniform(-0.02, 0.15, m)      # unsorted, some ahead of time
            v = rng.normal(0.0, 90.0, (m, spec.channel_count))
            v[rng.random(v.shape) < 0.05] = np.nan
            al.push(n, v, ts)
            pending[n][0].append(ts)
            pending[n][1].append(v)
        t += float(rng.uniform(0.0, 0.2))              # 0 to 4 frames per pop
        chunk = al.pop_ready(t)
        k1 = k0 + len(chunk.index)
        off = 0
        for n in STREAM_ORDER:
            spec = STREAMS[n]
            ts = np.concatenate(pending[n][0])
            vals = np.concatenate(pending[n][1])
            ref = _reference(ts, vals, spec.kinds, start, rate, k0, k1)
            got = chunk.frames[:, off:off + spec.channel_count].astype(np.float64)
            agg = [j for j, kind in enumerate(spec.kinds) if AGGREGATION[kind] not in ("last", "circmean")]
            circ = [j for j, kind in enumerate(spec.kinds) if AGGREGATION[kind] == "circmean"]
            # the chunk holds float32; the reference goes through the same cast. Mean, rms and
            # max are exact by construction: the same IEEE adds/products (then a division, a
            # sqrt) in sample order from 0 on every CPU. The circular mean is not: np.sin, np.cos
            # and np.arctan2 of a column group and of one column are other array layouts, for
            # which numpy may pick its SIMD (SVML) or its scalar loop, and those differ in the
            # last float64 bit; after the float32 cast that is at most one float32 ulp.
            np.testing.assert_array_equal(got[:, agg], ref[:, agg].astype(np.float32))
            g, r = got[:, circ].astype(np.float32), ref[:, circ].astype(np.float32)
            np.testing.assert_array_equal(np.isnan(g), np.isnan(r))
            np.testing.assert_array_max_ulp(g[~np.isnan(r)], r[~np.isnan(r)], maxulp=1)
            checked += (len(agg) + len(circ)) * (k1 - k0)
            # keep what is not yet framed (later frames), as the aligner does
            keep = np.floor((ts - start) * rate) >= k1
            pending[n] = ([ts[keep]], [vals[keep]])
            off += spec.channel_count
        k0 = k1
    assert checked > 500
