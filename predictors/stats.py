"""Significance as the paper tests it: block-design ANOVA and Tukey's HSD post-hoc test.

Zhou & Wachs compare methods by a block-design ANOVA (Kirk 1982) with the F1
score as the response, the method (feature set, algorithm, fusion
configuration) as the treatment factor and the cross-validation fold and the
fraction τ as blocks, followed by Tukey's post-hoc test (α = 0.05). This module
does exactly that, for any long-format table:

- :func:`block_anova`: the additive model ``response ~ treatment + block_1 +
  ... + block_b`` (no interactions) fitted by least squares; sums of squares
  of type I (sequential, treatment first) or type II (each factor after all
  the others; equal to type III in an additive model), F statistics and
  p-values from :data:`scipy.stats.f`.
- :func:`tukey_hsd`: all pairwise differences of the treatment's least-squares
  means with the ANOVA's mean squared error and error degrees of freedom,
  confidence intervals and p-values adjusted by the studentized range
  (:data:`scipy.stats.studentized_range`; Tukey–Kramer when group sizes
  differ). In the balanced designs of the paper the least-squares means are
  the plain treatment means; without blocks the result equals
  :func:`scipy.stats.tukey_hsd`.
- :func:`long_table` and :func:`compare_methods` turn per-fold, per-τ F1 of
  several methods into that table and run both.

The paper calls the blocks random factors. In this additive design the F test
of the treatment is the same whether the blocks are taken as fixed or random
(with no treatment × block interaction, the treatment's expected mean square
exceeds the error's by the treatment effect alone), so the blocks are fitted
as fixed effects. Any treatment × block interaction (a method that is better
early but not late, say) is pooled into the error, as in the paper's model.

References
----------
.. [1] R. E. Kirk, *Experimental Design: Procedures for the Behavioral
   Sciences*, 2nd ed., Brooks/Cole, 1982 (randomized block designs).
.. [2] D. C. Montgomery, *Design and Analysis of Experiments*, Wiley,
   ch. 4 (the randomized complete block design; Tukey's test).
.. [3] J. W. Tukey, "Comparing individual means in the analysis of
   variance", Biometrics 5 (1949) 99–114.
.. [4] T. Zhou and J. P. Wachs, section VI (the block-design ANOVA of each
   experiment).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats as _sps

from evidence.exceptions import EvidenceError

__all__ = ["StatsInputError", "AnovaRow", "AnovaResult", "TukeyPair", "TukeyResult",
           "block_anova", "tukey_hsd", "long_table", "compare_methods"]


class StatsInputError(EvidenceError, ValueError):
    """A table that the ANOVA or Tukey's test cannot be run on."""


@dataclass(frozen=True)
class AnovaRow:
    """One line of an ANOVA table (``f`` and ``p`` are None for the error and total)."""

    source: str
    df: int
    ss: float
    ms: float | None
    f: float | None
    p: float | None


@dataclass(frozen=True)
class AnovaResult:
    """An ANOVA table with what Tukey's test needs.

    Attributes
    ----------
    rows : tuple of AnovaRow
        The treatment, each block, ``'Error'`` and ``'Total'``.
    response, treatment : str
    blocks : tuple of str
    ss_type : int
        1 (sequential, in the order treatment, blocks) or 2.
    mse : float
        Mean squared error of the additive model.
    df_error : int
    n : int
        Number of observations.
    """

    rows: tuple[AnovaRow, ...]
    response: str
    treatment: str
    blocks: tuple[str, ...]
    ss_type: int
    mse: float
    df_error: int
    n: int
    _fit: Any = field(default=None, repr=False, compare=False)

    def __getitem__(self, source: str) -> AnovaRow:
        for row in self.rows:
            if row.source == source:
                return row
        raise KeyError(f"AnovaResult has no row {source!r}; rows: "
                       f"{[r.source for r in self.rows]}")

    @property
    def p(self) -> float:
        """p-value of the treatment."""
        return float(self[self.treatment].p)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"response": self.response, "treatment": self.treatment,
                "blocks": list(self.blocks), "ss_type": self.ss_type, "mse": self.mse,
                "df_error": self.df_error, "n": self.n,
                "rows": [row.__dict__.copy() for row in self.rows]}

    def to_markdown(self) -> str:
        """The table as Markdown (SS, MS and F to 4 significant digits, p to 3)."""
        lines = ["| source | df | SS | MS | F | p |", "|---|---:|---:|---:|---:|---:|"]
        for r in self.rows:
            ms = "" if r.ms is None else f"{r.ms:.4g}"
            f = "" if r.f is None else f"{r.f:.4g}"
            p = "" if r.p is None else (f"{r.p:.3g}" if r.p >= 1e-3 else "< 0.001")
            lines.append(f"| {r.source} | {r.df} | {r.ss:.4g} | {ms} | {f} | {p} |")
        return "\n".join(lines)

    def __repr__(self) -> str:
        t = self[self.treatment]
        return (f"AnovaResult({self.response} ~ {' + '.join((self.treatment,) + self.blocks)}, "
                f"F({t.df}, {self.df_error})={t.f:.4g}, p={t.p:.3g}, type {self.ss_type})")


@dataclass(frozen=True)
class TukeyPair:
    """One pairwise comparison ``a - b``."""

    a: Any
    b: Any
    diff: float
    se: float
    q: float
    p: float
    low: float
    high: float
    reject: bool


@dataclass(frozen=True)
class TukeyResult:
    """Tukey's HSD: every pair of treatment levels.

    Attributes
    ----------
    levels : tuple
        Treatment levels, sorted.
    means : tuple of float
        Their least-squares means (plain means in a balanced design).
    pairs : tuple of TukeyPair
        ``(levels[i], levels[j])`` for i < j, difference ``mean_i - mean_j``.
    alpha : float
    mse : float
    df_error : int
    """

    levels: tuple[Any, ...]
    means: tuple[float, ...]
    pairs: tuple[TukeyPair, ...]
    alpha: float
    mse: float
    df_error: int

    def pair(self, a: Any, b: Any) -> TukeyPair:
        """The comparison ``a - b`` (sign flipped if stored as ``b - a``)."""
        for p in self.pairs:
            if (p.a, p.b) == (a, b):
                return p
            if (p.a, p.b) == (b, a):
                return TukeyPair(a, b, -p.diff, p.se, p.q, p.p, -p.high, -p.low, p.reject)
        raise KeyError(f"TukeyResult: no pair ({a!r}, {b!r}); levels {list(self.levels)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"levels": [_plain(v) for v in self.levels], "means": list(self.means),
                "alpha": self.alpha, "mse": self.mse, "df_error": self.df_error,
                "pairs": [{**p.__dict__, "a": _plain(p.a), "b": _plain(p.b),
                           "reject": bool(p.reject)} for p in self.pairs]}

    def to_markdown(self) -> str:
        """The comparisons as Markdown."""
        ci = f"{100 * (1 - self.alpha):g} % CI"
        lines = [f"| a | b | a − b | {ci} | p (adj.) | significant |",
                 "|---|---|---:|---|---:|---|"]
        for p in self.pairs:
            pv = f"{p.p:.3g}" if p.p >= 1e-3 else "< 0.001"
            lines.append(f"| {p.a} | {p.b} | {p.diff:.4g} | [{p.low:.4g}, {p.high:.4g}] | {pv} "
                         f"| {'yes' if p.reject else 'no'} |")
        return "\n".join(lines)


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


# ---------------------------------------------------------------------------------------


def _columns(data: Mapping[str, Any], names: Sequence[str], owner: str) -> dict[str, np.ndarray]:
    if not isinstance(data, Mapping):
        raise StatsInputError(f"The 'data' parameter of {owner} must be a mapping of column "
                              f"name to array (a long table); got {type(data).__name__}")
    cols: dict[str, np.ndarray] = {}
    n = None
    for name in names:
        if name not in data:
            raise StatsInputError(f"{owner}: column {name!r} is not in 'data' (columns: "
                                  f"{sorted(data)})")
        col = np.asarray(data[name])
        if col.ndim != 1:
            raise StatsInputError(f"{owner}: column {name!r} must be 1-D; got shape {col.shape}")
        if n is not None and col.shape[0] != n:
            raise StatsInputError(f"{owner}: column {name!r} has {col.shape[0]} rows, the "
                                  f"others {n}")
        n = col.shape[0]
        cols[name] = col
    return cols


def _dummies(codes: np.ndarray, k: int) -> np.ndarray:
    """Treatment coding: one column per level but the first."""
    out = np.zeros((codes.size, max(k - 1, 0)))
    rows = np.flatnonzero(codes > 0)
    out[rows, codes[rows] - 1] = 1.0
    return out


@dataclass
class _Fit:
    X: np.ndarray
    beta: np.ndarray
    cov_unscaled: np.ndarray
    treatment_cols: slice
    levels: np.ndarray
    block_sizes: tuple[int, ...]


def _rss(X: np.ndarray, y: np.ndarray) -> tuple[float, int]:
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ beta
    return float(r @ r), int(np.linalg.matrix_rank(X))


def block_anova(data: Mapping[str, Any], response: str = "f1", treatment: str = "method",
                blocks: Sequence[str] = ("fold", "tau"), ss_type: int = 2) -> AnovaResult:
    """Block-design ANOVA: ``response ~ treatment + blocks`` (additive), by least squares.

    Parameters
    ----------
    data : mapping of str to array_like, each shape (n,)
        A long table: one row per observation (e.g. method × fold × τ).
    response : str
        The numeric response column (the paper's: F1).
    treatment : str
        The factor under test (method).
    blocks : sequence of str
        Blocking factors (the paper's: fold and τ; also the feature set in
        its LSTM-vs-DTW comparison). Empty for a one-way ANOVA.
    ss_type : {1, 2}
        Type I: sequential, treatment first, then the blocks in order. Type
        II: each factor adjusted for all others (= type III here, the model
        having no interactions). Equal in balanced designs.

    Returns
    -------
    AnovaResult

    Raises
    ------
    StatsInputError
        Missing or mis-shaped columns, NaN responses, a factor with one
        level, or no degrees of freedom left for the error.

    Examples
    --------
    >>> data = {"f1": [0.70, 0.80, 0.72, 0.85, 0.69, 0.83],
    ...         "method": ["dtw", "lstm"] * 3, "fold": [0, 0, 1, 1, 2, 2]}
    >>> res = block_anova(data, blocks=["fold"])
    >>> res
    AnovaResult(f1 ~ method + fold, F(1, 2)=105.3, p=0.00936, type 2)
    >>> round(res["method"].ss, 5), res.df_error
    (0.02282, 2)
    """
    if ss_type not in (1, 2):
        raise StatsInputError(f"The 'ss_type' parameter of block_anova must be 1 or 2; got "
                              f"{ss_type!r}")
    blocks = tuple(blocks)
    factors = (treatment,) + blocks
    if len(set(factors)) != len(factors) or response in factors:
        raise StatsInputError(f"block_anova: response, treatment and blocks must be distinct "
                              f"columns; got response={response!r}, treatment={treatment!r}, "
                              f"blocks={list(blocks)}")
    cols = _columns(data, (response,) + factors, "block_anova")
    y = cols[response].astype(float)
    if not np.all(np.isfinite(y)):
        bad = int(np.flatnonzero(~np.isfinite(y))[0])
        raise StatsInputError(f"block_anova: response {response!r} must be finite; got "
                              f"{y[bad]} at row {bad} (drop undefined F1 before testing)")
    n = y.size
    design = []
    levels_of = {}
    for f in factors:
        levels, codes = np.unique(cols[f], return_inverse=True)
        if levels.size < 2:
            raise StatsInputError(f"block_anova: factor {f!r} must have at least two levels; got "
                                  f"{levels.tolist()}")
        levels_of[f] = levels
        design.append(_dummies(codes, levels.size))
    one = np.ones((n, 1))
    full = np.hstack([one] + design)
    rss_full, rank_full = _rss(full, y)
    df_error = n - rank_full
    if df_error < 1:
        raise StatsInputError(f"block_anova: no degrees of freedom left for the error (n={n}, "
                              f"model rank={rank_full}); the design needs replication")
    mse = rss_full / df_error
    rows = []
    for i, f in enumerate(factors):
        if ss_type == 1:
            before = np.hstack([one] + design[:i])
            after = np.hstack([one] + design[: i + 1])
        else:
            before = np.hstack([one] + design[:i] + design[i + 1:])
            after = full
        rss_b, rank_b = _rss(before, y)
        rss_a, rank_a = _rss(after, y)
        df = rank_a - rank_b
        ss = max(rss_b - rss_a, 0.0)
        if df == 0:  # confounded with earlier terms
            rows.append(AnovaRow(f, 0, ss, None, None, None))
            continue
        ms = ss / df
        fstat = ms / mse if mse > 0 else float("inf")
        p = float(_sps.f.sf(fstat, df, df_error)) if mse > 0 else 0.0
        rows.append(AnovaRow(f, df, ss, ms, float(fstat), p))
    sst = float(((y - y.mean()) ** 2).sum())
    rows.append(AnovaRow("Error", df_error, rss_full, mse, None, None))
    rows.append(AnovaRow("Total", n - 1, sst, None, None, None))
    k = levels_of[treatment].size
    fit = _Fit(X=full, beta=np.linalg.lstsq(full, y, rcond=None)[0],
               cov_unscaled=np.linalg.pinv(full.T @ full), treatment_cols=slice(1, k),
               levels=levels_of[treatment],
               block_sizes=tuple(levels_of[b].size for b in blocks))
    return AnovaResult(rows=tuple(rows), response=response, treatment=treatment, blocks=blocks,
                       ss_type=ss_type, mse=float(mse), df_error=int(df_error), n=int(n),
                       _fit=fit)


def tukey_hsd(data: Mapping[str, Any] | None = None, response: str = "f1",
              treatment: str = "method", *, anova: AnovaResult | None = None,
              alpha: float = 0.05) -> TukeyResult:
    """Tukey's honestly significant difference test between every pair of treatment levels.

    With ``anova`` (from :func:`block_anova`) the differences are those of the
    treatment's least-squares estimates in the additive block model, their
    standard errors ``sqrt(MSE · c'(X'X)⁻¹c)`` and the error degrees of
    freedom are the ANOVA's; otherwise a one-way ANOVA of ``data`` supplies
    them. For each pair,

    .. math:: q = \\sqrt{2}\\,|\\hat d| / \\mathrm{SE}(\\hat d), \\quad
              p = P(Q_{k, ν} > q), \\quad
              \\hat d \\pm \\frac{q_{1-α; k, ν}}{\\sqrt 2} \\mathrm{SE}(\\hat d),

    with Q the studentized range of k levels and ν error degrees of freedom
    (Tukey–Kramer; in a balanced design SE = sqrt(2·MSE/n)).

    Parameters
    ----------
    data : mapping or None
        The long table (needed without ``anova``).
    response, treatment : str
    anova : AnovaResult or None
    alpha : float
        Family-wise error rate of the intervals and of ``reject``.

    Returns
    -------
    TukeyResult
    """
    if not 0 < alpha < 1:
        raise StatsInputError(f"The 'alpha' parameter of tukey_hsd must lie in (0, 1); got "
                              f"{alpha!r}")
    if anova is None:
        if data is None:
            raise StatsInputError("tukey_hsd needs 'data' or 'anova'; got neither")
        anova = block_anova(data, response=response, treatment=treatment, blocks=())
    fit: _Fit = anova._fit
    levels = fit.levels
    k = levels.size
    # Effects of the levels relative to the first (0 for the first), and their covariance.
    idx = np.arange(fit.treatment_cols.start, fit.treatment_cols.stop)
    effect = np.concatenate([[0.0], fit.beta[idx]])
    cov = np.zeros((k, k))
    cov[1:, 1:] = fit.cov_unscaled[np.ix_(idx, idx)] * anova.mse
    # LS means: intercept + effect + the block effects averaged over their levels.
    # Each block factor's effects are averaged over its levels (the first level's is 0).
    base = float(fit.beta[0])
    start = fit.treatment_cols.stop
    for size in fit.block_sizes:
        base += float(fit.beta[start:start + size - 1].sum()) / size
        start += size - 1
    means = base + effect
    q_crit = float(_sps.studentized_range.ppf(1 - alpha, k, anova.df_error))
    pairs = []
    for i in range(k):
        for j in range(i + 1, k):
            d = float(effect[i] - effect[j])
            var = cov[i, i] + cov[j, j] - 2 * cov[i, j]
            se = float(np.sqrt(max(var, 0.0)))
            q = float(np.sqrt(2) * abs(d) / se) if se > 0 else float("inf")
            p = float(_sps.studentized_range.sf(q, k, anova.df_error)) if se > 0 else 0.0
            half = q_crit * se / np.sqrt(2)
            pairs.append(TukeyPair(_plain(levels[i]), _plain(levels[j]), d, se, q, min(p, 1.0),
                                   d - half, d + half, bool(p < alpha)))
    return TukeyResult(levels=tuple(_plain(v) for v in levels),
                       means=tuple(float(m) for m in means), pairs=tuple(pairs), alpha=alpha,
                       mse=anova.mse, df_error=anova.df_error)


def long_table(values: Mapping[str, Any], taus: Sequence[float], response: str = "f1"
               ) -> dict[str, np.ndarray]:
    """A long table from per-fold, per-τ values of several methods.

    Parameters
    ----------
    values : mapping of method name to array_like, shape (R, n_taus)
        E.g. ``CVResult.f1_matrix()`` of each configuration (same folds).
    taus : sequence of float, shape (n_taus,)
    response : str
        Name of the response column.

    Returns
    -------
    dict
        Columns ``method``, ``fold``, ``tau`` and ``response``, each of length
        ``n_methods · R · n_taus``.

    Examples
    --------
    >>> t = long_table({"a": [[0.5, 0.6]], "b": [[0.7, 0.9]]}, taus=(0.5, 1.0))
    >>> t["method"].tolist(), t["tau"].tolist(), t["f1"].tolist()
    (['a', 'a', 'b', 'b'], [0.5, 1.0, 0.5, 1.0], [0.5, 0.6, 0.7, 0.9])
    """
    t = np.asarray(taus, dtype=float)
    methods, folds, tau_col, resp = [], [], [], []
    shape = None
    for name, v in values.items():
        a = np.asarray(v, dtype=float)
        if a.ndim != 2 or a.shape[1] != t.size:
            raise StatsInputError(f"long_table: values of {name!r} must have shape (R, "
                                  f"n_taus={t.size}); got {a.shape}")
        if shape is not None and a.shape != shape:
            raise StatsInputError(f"long_table: every method needs the same folds; {name!r} "
                                  f"has shape {a.shape}, the first {shape}")
        shape = a.shape
        r = a.shape[0]
        methods += [name] * a.size
        folds += np.repeat(np.arange(r), t.size).tolist()
        tau_col += np.tile(t, r).tolist()
        resp += a.ravel().tolist()
    return {"method": np.array(methods), "fold": np.array(folds), "tau": np.array(tau_col),
            response: np.array(resp)}


def compare_methods(values: Mapping[str, Any], taus: Sequence[float], alpha: float = 0.05,
                    ss_type: int = 2, extra_blocks: Mapping[str, Any] | None = None,
                    dropna: bool = True) -> dict[str, Any]:
    """The paper's test: block ANOVA of F1 (method; fold and τ as blocks), then Tukey.

    Parameters
    ----------
    values : mapping of method to (R, n_taus) F1
    taus : sequence of float
    alpha : float
    ss_type : {1, 2}
    extra_blocks : mapping or None
        Further block columns, one value per row of :func:`long_table`
        (e.g. the feature set when comparing LSTM with DTW over feature sets).
    dropna : bool
        Leave out observations whose F1 is NaN (undefined in a fold, see
        :func:`predictors.evaluation.f1_at_taus`); otherwise they are an error.

    Returns
    -------
    dict
        ``{"anova": AnovaResult, "tukey": TukeyResult, "table": long table,
        "n_dropped": int}``.
    """
    table = long_table(values, taus)
    blocks = ["fold", "tau"]
    if extra_blocks:
        n_rows = table["f1"].size
        for name, col in extra_blocks.items():
            col = np.asarray(col)
            if col.shape != (n_rows,):
                raise StatsInputError(f"compare_methods: extra block {name!r} must have one "
                                      f"value per row ({n_rows},); got shape {col.shape}")
            table[name] = col
            blocks.append(name)
    n_dropped = 0
    if dropna:
        ok = np.isfinite(table["f1"])
        n_dropped = int((~ok).sum())
        table = {k: v[ok] for k, v in table.items()}
    anova = block_anova(table, response="f1", treatment="method", blocks=blocks,
                        ss_type=ss_type)
    return {"anova": anova, "tukey": tukey_hsd(anova=anova, alpha=alpha), "table": table,
            "n_dropped": n_dropped}
