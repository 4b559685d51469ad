"""Estimate K, the number of speed levels of the (unknown) safety function, from observed s.

The paper (Sec. IV-A) clusters the observed scaling values and takes the number of clusters
as K: k-means for every k in [2, k_max] on a subsample, and the k with the best silhouette
score. A staircase gives exactly K distinct values (silhouette 1 at the true K); a continuous
safety function gives a small K chosen by the silhouette.
"""

from __future__ import annotations

import warnings

import numpy as np


def estimate_k(s: np.ndarray, k_max: int = 25, sample: int = 4000, seed: int = 0) -> int:
    from sklearn.cluster import KMeans
    from sklearn.metrics import silhouette_score

    s = np.asarray(s, dtype=float).ravel()
    s = s[~np.isnan(s)]
    if s.size == 0:
        raise ValueError("no speed scaling values to cluster")
    rng = np.random.default_rng(seed)
    if s.size > sample:
        s = rng.choice(s, sample, replace=False)
    distinct = np.unique(np.round(s, 4))
    if distinct.size <= 2:
        return max(1, int(distinct.size))
    x = s.reshape(-1, 1)
    best_k, best = 2, -np.inf
    for k in range(2, min(k_max, distinct.size) + 1):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            labels = KMeans(n_clusters=k, n_init=3, random_state=seed).fit_predict(x)
        if np.unique(labels).size < 2:
            continue
        score = silhouette_score(x, labels)
        if score > best + 1e-9:
            best_k, best = k, score
    return best_k
