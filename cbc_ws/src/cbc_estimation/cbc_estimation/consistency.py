"""Is a filter's covariance right?  The NEES and the tests it supports.

The normalised estimation error squared of an error e with covariance P, e^T P^-1 e, is
chi-square with dim(e) degrees of freedom for a consistent filter.  Its samples along one track
are correlated in time, so the textbook band of their average (which treats them as
independent) is far too narrow for a long run.  This module gives the tests `cbc bench plkf`
reports:

  average_band         the 95% chi-square band of an average of k independent samples
  clustered_mean_ci    a 95% interval of the average that treats each track (or episode) as
                       one cluster of correlated samples: the test these samples support
  axis_nees            the NEES along single axes (line of sight, across it, vertical, planar
                       velocity): where an inconsistency sits
  monte_carlo_cells    Bar-Shalom's test over independent Monte Carlo runs, cell by cell
  bisect_nees          the filter setting at which an average NEES equals its dof
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from scipy.stats import chi2, t as student_t


def average_band(dof: int, samples: int) -> tuple[float, float]:
    """The two-sided 95% band of the average of `samples` independent chi^2(dof) values."""
    return float(chi2.ppf(0.025, dof * samples) / samples), float(chi2.ppf(0.975, dof * samples) / samples)


def clustered_mean_ci(values: np.ndarray, clusters: list, few_clusters: bool = False) -> tuple[float, float]:
    """95% interval of the mean of `values` when samples of one cluster (one track, or one
    episode) are correlated: the cluster-robust standard error
    sqrt(sum_c (sum_{i in c} (x_i - mean))^2) / n, times 1.96.  few_clusters (a handful of
    episodes): that error times sqrt(G / (G - 1)) and Student's t quantile with G - 1 dof
    instead, G clusters; for clusters of equal size that is the t interval of the G
    cluster means."""
    values = np.asarray(values, float)
    _, cluster = np.unique(np.asarray(clusters), axis=0, return_inverse=True)
    resid = np.bincount(cluster.ravel(), weights=values - values.mean())
    se = float(np.sqrt(np.sum(resid ** 2)) / len(values))
    quantile = 1.96
    if few_clusters:
        groups = len(resid)
        if groups < 2:
            return float("nan"), float("nan")
        se *= np.sqrt(groups / (groups - 1))
        quantile = float(student_t.ppf(0.975, groups - 1))
    return float(values.mean() - quantile * se), float(values.mean() + quantile * se)


def axis_nees(err: np.ndarray, P: np.ndarray, p_true: np.ndarray) -> dict:
    """NEES of the error err = [p, v] (6) with covariance P (6x6) along the true horizontal
    line of sight (radial), across it (tangential), along z, and of the planar velocity."""
    radial = np.r_[p_true[:2] / np.linalg.norm(p_true[:2]), 0.0]
    tangential = np.array([-radial[1], radial[0], 0.0])

    def along(axis: np.ndarray) -> float:
        return float((axis @ err[:3]) ** 2 / (axis @ P[:3, :3] @ axis))
    return {"plkf_nees_radial": along(radial), "plkf_nees_tangential": along(tangential),
            "plkf_nees_vertical": float(err[2] ** 2 / P[2, 2]),
            "plkf_nees_planar_velocity": float(err[3:5] @ np.linalg.solve(P[3:5, 3:5], err[3:5]))}


def monte_carlo_cells(cells: dict, groups_of: dict, dof: int, runs: int, min_share: float = 0.9) -> dict:
    """The textbook NEES test (Bar-Shalom, Li, Kirubarajan, Estimation with Applications to
    Tracking and Navigation, 5.4.2): at each cell (an observer, a neighbour, a step) the NEES
    averaged over m independent Monte Carlo runs is chi^2(m dof) / m for a consistent filter,
    so about 95% of the cells fall in its two-sided 95% band.  cells {cell: [NEES of each run
    that saw it]}; cells seen in fewer than `min_share` of the `runs` are left out.  Unlike the
    band of one long average, this needs no independence between the steps of a track.
    Returns {group: figures} for "all" and each group of groups_of {cell: group}."""
    band = {}                          # runs seen -> (low, high) of chi^2(runs dof) / runs
    verdicts = defaultdict(list)       # group -> (average, -1 below / 0 in / 1 above) per cell
    for cell, values in cells.items():
        m = len(values)
        if m < min_share * runs:
            continue
        if m not in band:
            band[m] = average_band(dof, m)
        a = float(np.mean(values))
        verdict = -1 if a < band[m][0] else 1 if a > band[m][1] else 0
        for group in ("all", groups_of[cell]):
            verdicts[group].append((a, verdict))
    low, high = average_band(dof, runs)
    out = {}
    for group in ["all"] + sorted(g for g in verdicts if g != "all"):
        v = np.asarray(verdicts[group], float).reshape(-1, 2)
        k = max(len(v), 1)
        out[group] = {"pairs": group, "dof": dof, "runs": runs, "cells": len(v),
                      "average": float(v[:, 0].mean()) if len(v) else float("nan"),
                      "share_in_band": float(np.sum(v[:, 1] == 0) / k), "share_below": float(np.sum(v[:, 1] < 0) / k),
                      "share_above": float(np.sum(v[:, 1] > 0) / k), "band_low": low, "band_high": high}
    return out


def bisect_nees(nees, dof: int, lo: float, hi: float, iterations: int) -> tuple[float, list]:
    """The log10 of a filter setting at which nees(10 ** x), an average NEES, is dof, by
    bisection on x in [lo, hi]; the NEES must fall as the setting grows (a more cautious
    filter).  Returns (setting, [(setting, anees), ...])."""
    tried = []
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        anees = float(nees(10 ** mid))
        tried.append((10 ** mid, anees))
        lo, hi = (lo, mid) if anees < dof else (mid, hi)
    return 10 ** (0.5 * (lo + hi)), tried


def bisection_end(tried: list, dof: int) -> str | None:
    """Whether bisect_nees never bracketed its dof: "upper" when every setting tried left the NEES
    at or above dof (the result is the search's upper end, still overconfident), "lower" when every
    one left it below (its lower end, still cautious), None when the dof was bracketed."""
    if all(anees >= dof for _, anees in tried):
        return "upper"
    if all(anees < dof for _, anees in tried):
        return "lower"
    return None


def bisection_end_note(tried: list, dof: int, setting: str) -> str | None:
    """The words for a bisection that never bracketed its dof (bisection_end), or None: the
    result is then a bound, which a table or a log must say where the value is read."""
    end = bisection_end(tried, dof)
    if end is None:
        return None
    side, state = ("above", "overconfident") if end == "upper" else ("below", "cautious")
    return f"the search's {end} end: the NEES is {side} {dof} at every {setting} tried ({state} still)"
