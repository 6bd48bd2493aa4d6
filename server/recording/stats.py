"""Feature statistics in LeRobot's layout: min, max, mean, std, count and quantiles q01..q99.

Numeric features: per dimension over an episode's frames (shape (n,), count shape (1,)).
Video features: per channel over the pixels of the frames, in [0, 1], shape (3, 1, 1); computed
exactly from 256-bin histograms of a pixel subsample of every frame (uint8 values make the
histogram exact). Dataset stats aggregate episode stats weighted by count (parallel variance;
quantiles as count-weighted means, as LeRobot does).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

QUANTILES: dict[str, float] = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILES)
# Every PIXEL_STRIDE-th row and column of each frame enters the image statistics.
PIXEL_STRIDE = 4

Stats = dict[str, np.ndarray]


def numeric_stats(values: np.ndarray) -> Stats:
    """Stats of one episode's (frames, n) array, per dimension."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    out: Stats = {
        "min": x.min(axis=0),
        "max": x.max(axis=0),
        "mean": x.mean(axis=0),
        "std": x.std(axis=0),
        "count": np.array([x.shape[0]], dtype=np.int64),
    }
    qs = np.quantile(x, list(QUANTILES.values()), axis=0)
    for i, key in enumerate(QUANTILES):
        out[key] = qs[i]
    return out


class ImageStats:
    """Running per-channel histogram of uint8 frames; ``result()`` gives LeRobot's image stats."""

    def __init__(self) -> None:
        self.hist = np.zeros((3, 256), dtype=np.int64)
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        sub = frame[::PIXEL_STRIDE, ::PIXEL_STRIDE]
        for c in range(3):
            self.hist[c] += np.bincount(sub[..., c].ravel(), minlength=256)
        self.frames += 1

    def result(self) -> Stats:
        levels = np.arange(256, dtype=np.float64) / 255.0
        n = self.hist.sum(axis=1).astype(np.float64)
        mean = (self.hist * levels).sum(axis=1) / n
        var = (self.hist * (levels[None, :] - mean[:, None]) ** 2).sum(axis=1) / n
        nonzero = self.hist > 0
        vmin = np.array([levels[np.argmax(row)] for row in nonzero])
        vmax = np.array([levels[255 - np.argmax(row[::-1])] for row in nonzero])
        cum = np.cumsum(self.hist, axis=1)
        out: Stats = {"min": vmin, "max": vmax, "mean": mean, "std": np.sqrt(var)}
        for key, q in QUANTILES.items():
            out[key] = np.array([levels[np.searchsorted(cum[c], q * n[c])] for c in range(3)])
        shaped = {k: v.reshape(3, 1, 1) for k, v in out.items()}
        shaped["count"] = np.array([self.frames], dtype=np.int64)
        return shaped


def aggregate(stats_list: Iterable[Mapping[str, np.ndarray]]) -> Stats:
    """One feature's stats over several episodes."""
    items = list(stats_list)
    counts = np.stack([np.asarray(s["count"], dtype=np.float64) for s in items])
    means = np.stack([np.asarray(s["mean"], dtype=np.float64) for s in items])
    w = counts.reshape(counts.shape[0], *([1] * (means.ndim - 1)))
    total = counts.sum(axis=0)
    wt = w.sum(axis=0)
    mean = (means * w).sum(axis=0) / wt
    var = ((np.stack([np.asarray(s["std"]) ** 2 for s in items]) + (means - mean) ** 2) * w).sum(axis=0) / wt
    out: Stats = {
        "min": np.min(np.stack([s["min"] for s in items]), axis=0),
        "max": np.max(np.stack([s["max"] for s in items]), axis=0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": total.astype(np.int64),
    }
    for key in QUANTILES:
        out[key] = (np.stack([np.asarray(s[key], dtype=np.float64) for s in items]) * w).sum(axis=0) / wt
    return out


def aggregate_all(episodes: Iterable[Mapping[str, Mapping[str, np.ndarray]]]) -> dict[str, Stats]:
    eps = list(episodes)
    keys = sorted({k for ep in eps for k in ep})
    return {k: aggregate([ep[k] for ep in eps if k in ep]) for k in keys}


def to_json(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


def from_json(obj: Mapping[str, Mapping[str, list]]) -> dict[str, Stats]:
    return {k: {s: np.asarray(v) for s, v in st.items()} for k, st in obj.items()}
