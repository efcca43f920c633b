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
- :func:`fold_summary_anova`: the same test on one value per (fold,
  configuration) -- e.g. F1 averaged over τ -- as a repeated-measures
  (randomised-block) ANOVA with the folds as blocks, Tukey's HSD, and the
  Greenhouse–Geisser and Huynh–Feldt corrections for non-sphericity.

Which to use: the paper's design counts every (fold, τ) as an observation,
but the ten τ of one fold are prefixes of the same test segments, scored by the
same trained models, so they are strongly correlated rather than independent
replicates; the error degrees of freedom (hundreds) and so the p-values (1e-67
and the like) are overstated. The folds are the independent units (different
held-out subjects, different training sets): :func:`fold_summary_anova`
summarises each fold first and tests on the folds alone, which is the honest
test of a difference between configurations. :func:`compare_methods` stays for
reproducing the paper's own test.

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
.. [5] S. W. Greenhouse, S. Geisser, "On methods in the analysis of profile
   data", Psychometrika 24 (1959) 95–112; H. Huynh, L. S. Feldt, "Estimation
   of the Box correction for degrees of freedom from sample data in randomized
   block and split-plot designs", J. Educ. Stat. 1 (1976) 69–82; J. W.
   Mauchly, "Significance test for sphericity of a normal n-variate
   distribution", Ann. Math. Stat. 11 (1940) 204–209.
.. [6] A. Field, *Discovering Statistics Using SPSS*, 3rd ed., Sage, 2009
   (repeated-measures designs; the "Bushtucker" example of the tests).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats as _sps

from predictors.exceptions import PredictorError

__all__ = ["StatsInputError", "AnovaRow", "AnovaResult", "TukeyPair", "TukeyResult",
           "block_anova", "tukey_hsd", "long_table", "compare_methods", "fold_summary_anova"]


class StatsInputError(PredictorError):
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


def _helmert(k: int) -> np.ndarray:
    """``(k - 1, k)`` orthonormal contrasts (rows orthogonal to the ones vector)."""
    c = np.zeros((k - 1, k))
    for i in range(1, k):
        c[i - 1, :i] = 1.0
        c[i - 1, i] = -float(i)
        c[i - 1] /= np.sqrt(i * (i + 1.0))
    return c


def _sphericity(y: np.ndarray, f: float, df_t: int, df_e: int) -> dict[str, Any] | None:
    """Greenhouse–Geisser, Huynh–Feldt and Mauchly for a ``(n blocks, k levels)`` table."""
    n, k = y.shape
    d = k - 1
    sig = _helmert(k) @ np.cov(y, rowvar=False, ddof=1) @ _helmert(k).T
    tr, tr2 = float(np.trace(sig)), float(np.trace(sig @ sig))
    if not (tr > 0 and tr2 > 0):
        return None  # no variation of the differences between levels: nothing to correct
    gg = min(1.0, tr * tr / (d * tr2))
    den = d * (n - 1 - d * gg)
    hf = 1.0 if den <= 0 else min(1.0, (n * d * gg - 2.0) / den)
    out: dict[str, Any] = {
        "epsilon_gg": gg, "epsilon_hf": hf,
        "p_gg": float(_sps.f.sf(f, gg * df_t, gg * df_e)),
        "p_hf": float(_sps.f.sf(f, hf * df_t, hf * df_e)),
        "mauchly_w": None, "mauchly_chi2": None, "mauchly_df": None, "mauchly_p": None,
    }
    if d >= 2 and n - 1 >= d:  # Mauchly needs a full-rank covariance of d >= 2 contrasts
        w = float(np.linalg.det(sig) / (tr / d) ** d)
        if w > 0:
            chi2 = -((n - 1) - (2 * d * d + d + 2) / (6 * d)) * np.log(w)
            dfm = d * (d + 1) // 2 - 1
            out.update(mauchly_w=w, mauchly_chi2=float(chi2), mauchly_df=dfm,
                       mauchly_p=float(_sps.chi2.sf(chi2, dfm)))
    return out


def fold_summary_anova(values: Mapping[Any, Any], *, folds: Sequence[Any] | None = None,
                       treatment: Mapping[Any, Any] | None = None,
                       extra_blocks: Mapping[str, Mapping[Any, Any]] | None = None,
                       response: str = "f1", alpha: float = 0.05, ss_type: int = 2,
                       dropna: bool = True) -> dict[str, Any]:
    """Repeated-measures (randomised-block) ANOVA on one summary per fold, and Tukey's HSD.

    Each configuration contributes one value per cross-validation fold (e.g.
    its F1 averaged over τ); the folds are the blocks, the configuration (or
    the treatment level it maps to) the treatment:

    .. math:: y_{cr} = μ + α_c + β_r + ε_{cr},

    fitted by :func:`block_anova` (``response ~ method + fold [+ extra
    blocks]``) and followed by :func:`tukey_hsd` on its mean squared error. With
    ``k`` configurations and ``R`` folds the error has ``(k - 1)(R - 1)``
    degrees of freedom (33 for 4 configurations on 12 folds) -- not the
    ``kRT - k - R - T + 2`` (456 with 10 τ) of the per-τ table, which counts
    the ``T`` correlated τ of one fold as independent observations (see the
    module docstring).

    The F test of a one-factor repeated-measures design assumes sphericity
    (equal variances of all pairwise differences between configurations).
    Where the design is one (each configuration its own level, no extra
    blocks) the result also gives the Greenhouse–Geisser and Huynh–Feldt
    estimates of Box's ε and the p-values with both degrees of freedom scaled
    by ε, and Mauchly's test; with two configurations ε = 1 and the test is the
    paired t-test. Read ``p_gg`` (always valid, conservative) rather than the
    uncorrected ``p`` when ``k > 2``. Tukey's intervals use the pooled error and
    so assume sphericity too.

    Parameters
    ----------
    values : mapping of configuration to array_like, shape (R,) or (R, T)
        One value per fold, every configuration on the same folds in the same
        order. A 2-D array holds per-fold, per-τ values (``CVResult.f1_matrix()``);
        each fold is then summarised by the mean over the τ that are finite for
        *every* configuration in that fold, so that all configurations of a fold
        are averaged over the same τ.
    folds : sequence, shape (R,), optional
        Fold labels (e.g. the held-out subject); default ``0 .. R-1``.
    treatment : mapping of configuration to level, optional
        Treatment level of each configuration (e.g. ``{"lstm_te_10": "LSTM",
        "dtw_te_10": "DTW", ...}``); default: the configuration itself.
    extra_blocks : mapping of block name to (mapping of configuration to level), optional
        Further blocking factors that vary between configurations, e.g.
        ``{"feature_set": {"lstm_te_10": "te_10", "dtw_te_10": "te_10", ...}}``
        when comparing LSTM with DTW over feature sets (the paper's VI-C).
    response : str
        Name of the response in the tables.
    alpha : float
        Family-wise error rate of Tukey's test.
    ss_type : {1, 2}
        As in :func:`block_anova` (the same in a complete design).
    dropna : bool
        Leave out every fold in which some configuration's summary is NaN
        (listwise deletion keeps the blocks complete); otherwise a NaN is an
        error.

    Returns
    -------
    dict
        ``anova`` (:class:`AnovaResult`), ``tukey`` (:class:`TukeyResult`),
        ``p`` (the treatment's uncorrected p-value), ``p_gg`` (Greenhouse–
        Geisser-corrected, None where ``sphericity`` is None), ``sphericity``
        (dict ``epsilon_gg``, ``epsilon_hf``, ``p_gg``, ``p_hf``,
        ``mauchly_w``, ``mauchly_chi2``, ``mauchly_df``, ``mauchly_p``; the
        Mauchly entries None for ``k = 2`` or ``R <= k - 1``; the whole entry
        None when the design is not one-factor or the differences do not
        vary), ``summary`` (configuration → per-fold values of the folds
        kept), ``folds`` (labels kept), ``folds_left_out`` (labels), ``n_taus``
        (per kept fold, the number of τ averaged; None for 1-D input) and
        ``table`` (the long table tested).

    Raises
    ------
    StatsInputError
        Fewer than two configurations, shapes that differ or are not 1-D/2-D,
        fold labels of the wrong length or repeated, configurations missing
        from ``treatment``/``extra_blocks``, NaN with ``dropna=False``, fewer
        than two complete folds, or what :func:`block_anova` refuses.

    Examples
    --------
    Montgomery's example 4.1 (four extrusion pressures, six resin batches as
    blocks) read as four configurations on six folds:

    >>> graft = {8500: [90.3, 89.2, 98.2, 93.9, 87.4, 97.9],
    ...          8700: [92.5, 89.5, 90.6, 94.7, 87.0, 95.8],
    ...          8900: [85.5, 90.8, 89.6, 86.2, 88.0, 93.4],
    ...          9100: [82.5, 89.5, 85.6, 87.4, 78.9, 90.7]}
    >>> out = fold_summary_anova(graft)
    >>> out["anova"]
    AnovaResult(f1 ~ method + fold, F(3, 15)=8.107, p=0.00192, type 2)
    >>> [(p.a, p.b) for p in out["tukey"].pairs if p.reject]
    [(8500, 9100), (8700, 9100)]
    >>> round(out["sphericity"]["epsilon_gg"], 3), round(out["p_gg"], 4)
    (0.897, 0.003)
    """
    owner = "fold_summary_anova"
    if not isinstance(values, Mapping) or len(values) < 2:
        raise StatsInputError(f"The 'values' parameter of {owner} must be a mapping of at least "
                              f"two configurations to per-fold values; got "
                              f"{type(values).__name__} of length "
                              f"{len(values) if hasattr(values, '__len__') else '?'}")
    configs = list(values)
    arrays = []
    for c in configs:
        try:
            a = np.asarray(values[c], dtype=float)
        except (TypeError, ValueError) as exc:
            raise StatsInputError(f"{owner}: values of {c!r} must be numeric; {exc}") from None
        if a.ndim not in (1, 2) or a.shape[0] == 0 or 0 in a.shape:
            raise StatsInputError(f"{owner}: values of {c!r} must have shape (R,) or (R, T) with "
                                  f"R, T >= 1; got {a.shape}")
        if arrays and a.shape != arrays[0].shape:
            raise StatsInputError(f"{owner}: every configuration needs the same folds (and τ); "
                                  f"{c!r} has shape {a.shape}, {configs[0]!r} {arrays[0].shape}")
        arrays.append(a)
    v = np.stack(arrays)  # (k, R) or (k, R, T)
    n_taus = None
    if v.ndim == 3:
        common = np.isfinite(v).all(axis=0)  # (R, T): τ defined for every configuration
        n_taus = common.sum(axis=1)
        with np.errstate(invalid="ignore"):
            summ = np.where(common, v, 0.0).sum(axis=2) / n_taus  # NaN where no common τ
    else:
        summ = v
    r = summ.shape[1]
    labels = np.arange(r) if folds is None else np.asarray(folds)
    if labels.shape != (r,):
        raise StatsInputError(f"The 'folds' parameter of {owner} must have one label per fold, "
                              f"shape ({r},); got shape {labels.shape}")
    if np.unique(labels).size != r:
        raise StatsInputError(f"The 'folds' parameter of {owner} must not repeat a label; got "
                              f"{labels.tolist()}")
    ok = np.isfinite(summ).all(axis=0)
    if not ok.all() and not dropna:
        i, j = np.argwhere(~np.isfinite(summ))[0]
        raise StatsInputError(f"{owner}: the summary of {configs[i]!r} in fold "
                              f"{_plain(labels[j])!r} is "
                              f"not finite (undefined F1); pass dropna=True to leave such folds "
                              f"out")
    if ok.sum() < 2:
        raise StatsInputError(f"{owner}: needs at least two folds where every configuration has "
                              f"a finite value; got {int(ok.sum())} of {r}")
    level = {c: c for c in configs}
    if treatment is not None:
        missing = [c for c in configs if c not in treatment]
        if missing:
            raise StatsInputError(f"The 'treatment' parameter of {owner} must give a level for "
                                  f"every configuration; missing {missing}")
        level = {c: treatment[c] for c in configs}
    extra = dict(extra_blocks or {})
    for name, mapping in extra.items():
        missing = [c for c in configs if c not in mapping]
        if missing:
            raise StatsInputError(f"{owner}: extra block {name!r} must give a level for every "
                                  f"configuration; missing {missing}")
    kept = np.flatnonzero(ok)
    n_kept = kept.size
    table: dict[str, Any] = {
        response: summ[:, kept].ravel(),
        "method": np.array([level[c] for c in configs for _ in range(n_kept)]),
        "fold": np.tile(labels[kept], len(configs)),
    }
    for name, mapping in extra.items():
        table[name] = np.array([mapping[c] for c in configs for _ in range(n_kept)])
    anova = block_anova(table, response=response, treatment="method",
                        blocks=["fold", *extra], ss_type=ss_type)
    tukey = tukey_hsd(anova=anova, alpha=alpha)
    one_factor = not extra and len(set(level.values())) == len(configs)
    sph = None
    if one_factor:
        t = anova[anova.treatment]
        sph = _sphericity(summ[:, kept].T, float(t.f), t.df, anova.df_error)
    return {"anova": anova, "tukey": tukey, "p": anova.p,
            "p_gg": None if sph is None else sph["p_gg"], "sphericity": sph,
            "summary": {c: summ[i, kept].copy() for i, c in enumerate(configs)},
            "folds": [_plain(x) for x in labels[kept]],
            "folds_left_out": [_plain(x) for x in labels[~ok]],
            "n_taus": None if n_taus is None else n_taus[kept].tolist(),
            "table": table}
