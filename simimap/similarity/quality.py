"""Scoring a road-similarity (or any road score) image against a true road mask: ROC-AUC (numpy only)."""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata


def roc_auc(scores: np.ndarray, labels: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Area under the ROC curve of `scores` (higher = more road-like) for boolean `labels` (True = road),
    over `valid` pixels (None = all). Ties count one half (Mann-Whitney U / (n_pos n_neg)).
    NaN when one class is empty."""
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels, dtype=bool)
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ in shape")
    if valid is not None:
        s, y = s[valid], y[valid]
    s, y = s.ravel(), y.ravel()
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = rankdata(s)
    return float((r[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))
