"""A session's live accuracy: its predictions scored as their truth arrives.

Each grid step's most-likely futures of the pedestrians detected then (and at the step before,
so that constant velocity has a velocity) wait, with the constant-velocity futures of the same
pedestrians, until the steps they predict are taken. A pedestrian detected at such a step scores
each prediction that named it: the displacement of the model's and of constant velocity's
point, and whether the truth lies inside each asked level's region (the ellipse of
(sigma * k, rho) about the most-likely point). At most 12 steps of predictions are kept.
"""

from __future__ import annotations

import numpy as np
from sattn_client.types import DT, HorizonQuality, LevelShare

from sattn.defaults import PRED_LEN as HORIZON

__all__ = ["SCORED_LEVELS", "Quality"]

SCORED_LEVELS = 16  # distinct levels a session scores; levels first asked after these are not
FORGET_AFTER = 1024  # pedestrian ids remembered before those without waiting predictions go


class Quality:
    """Per horizon (1 to 12 steps): matured predictions, their errors and the shares inside."""

    def __init__(self, calibration_step: float = 0.0) -> None:
        self.gain = calibration_step
        # online calibration: each (level, step)'s log factor on the checkpoint's
        self.offset = np.zeros((SCORED_LEVELS, HORIZON))
        self._keys: dict[str, int] = {}  # pedestrian id -> a number of this session's own
        self._next = 0  # the next pedestrian's number
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None  # step, keys, xy (sorted)
        # the waiting predictions, one row per pedestrian and step they were made at
        self._step: np.ndarray = np.zeros(0, np.int64)  # (R,)
        self._key: np.ndarray = np.zeros(0, np.int64)  # (R,)
        self._mean: np.ndarray = np.zeros((0, HORIZON, 2))  # (R, 12, 2) metres
        self._cv: np.ndarray = np.zeros((0, HORIZON, 2))  # (R, 12, 2) metres
        self._sigma: np.ndarray = np.ones((0, HORIZON, 2))  # (R, 12, 2) metres
        self._rho: np.ndarray = np.zeros((0, HORIZON))  # (R, 12)
        # (R, L, 12) the factors of each level, NaN where not asked
        self._scale: np.ndarray = np.full((0, SCORED_LEVELS, HORIZON), np.nan)
        self.levels: list[float] = []  # the levels scored, in the order first asked
        self.count = np.zeros(HORIZON, np.int64)
        self.error = np.zeros(HORIZON)  # metres, summed
        self.cv_error = np.zeros(HORIZON)
        self.asked = np.zeros((SCORED_LEVELS, HORIZON), np.int64)
        self.inside = np.zeros((SCORED_LEVELS, HORIZON), np.int64)

    def step(self, step: int, ids: list[str], xy: np.ndarray, mean: np.ndarray | None = None,
             sigma: np.ndarray | None = None, rho: np.ndarray | None = None,
             levels: tuple[float, ...] = (), scale: np.ndarray | None = None) -> None:
        """Grid step `step`: ids detected there at xy (n, 2) metres score the predictions that
        wait for them; then their own (mean, sigma (12, n, 2), rho (12, n), the factors
        scale (len(levels), 12)) wait. mean None: a step without a prediction."""
        for i in ids:
            if i not in self._keys:
                self._keys[i], self._next = self._next, self._next + 1
        keys = np.array([self._keys[i] for i in ids], np.int64)
        order = np.argsort(keys)
        keys, xy = keys[order], np.asarray(xy, np.float64).reshape(-1, 2)[order]
        self._score(step, keys, xy)
        last, self._last = self._last, (step, keys, xy)
        keep = self._step > step - HORIZON  # (their last horizon matures at this step or before)
        rows = [a[keep] for a in (self._step, self._key, self._mean, self._cv, self._sigma,
                                  self._rho, self._scale)]
        if mean is not None and last is not None and last[0] == step - 1 and len(keys):
            at = np.minimum(np.searchsorted(last[1], keys), max(len(last[1]) - 1, 0))
            had = last[1][at] == keys if len(last[1]) else np.zeros(len(keys), bool)  # (n,)
            if had.any():
                v = (xy[had] - last[2][at[had]]) / DT  # (m, 2) metres per second
                ahead = DT * np.arange(1, HORIZON + 1)[None, :, None]  # (1, 12, 1) s
                sel = order[had]  # (m,) the rows of the forecast, in key order
                scale_rows = np.full((len(sel), SCORED_LEVELS, HORIZON), np.nan)
                if levels and scale is not None:
                    for p, k in zip(levels, np.asarray(scale), strict=True):
                        j = self._level(p)
                        if j is not None:
                            scale_rows[:, j] = k
                new = (np.full(len(sel), step, np.int64), keys[had],
                       np.asarray(mean, np.float64)[:, sel].transpose(1, 0, 2),
                       xy[had][:, None] + v[:, None] * ahead,
                       np.asarray(sigma, np.float64)[:, sel].transpose(1, 0, 2),
                       np.asarray(rho, np.float64)[:, sel].T, scale_rows)
                rows = [np.concatenate([a, b]) for a, b in zip(rows, new, strict=True)]
        (self._step, self._key, self._mean, self._cv, self._sigma, self._rho,
         self._scale) = rows
        if len(self._keys) > max(FORGET_AFTER, 4 * len(self._key)):  # (amortized) ids no
            # prediction waits for are forgotten
            live = set(self._key.tolist()) | set(keys.tolist())
            self._keys = {i: k for i, k in self._keys.items() if k in live}

    def _level(self, p: float) -> int | None:
        if p not in self.levels and len(self.levels) < SCORED_LEVELS:
            self.levels.append(p)
        return self.levels.index(p) if p in self.levels else None

    def _score(self, step: int, keys: np.ndarray, xy: np.ndarray) -> None:
        h = step - self._step  # (R,) steps ahead
        if not len(keys) or not len(h):
            return
        at = np.minimum(np.searchsorted(keys, self._key), len(keys) - 1)
        hit = np.flatnonzero((keys[at] == self._key) & (h >= 1) & (h <= HORIZON))  # (r,)
        if not len(hit):
            return
        s = h[hit] - 1  # (r,) the step index into the 12
        truth = xy[at[hit]]  # (r, 2)
        mean, cv = self._mean[hit, s], self._cv[hit, s]  # (r, 2)
        np.add.at(self.count, s, 1)
        np.add.at(self.error, s, np.linalg.norm(truth - mean, axis=-1))
        np.add.at(self.cv_error, s, np.linalg.norm(truth - cv, axis=-1))
        sigma, rho = self._sigma[hit, s], self._rho[hit, s]  # (r, 2), (r,)
        d = (truth - mean) / sigma
        m = np.sqrt((d[:, 0] ** 2 + d[:, 1] ** 2 - 2 * rho * d[:, 0] * d[:, 1])
                    / (1 - rho**2))  # (r,) Mahalanobis distance
        k = self._scale[hit, :, s]  # (r, L)
        r, j = np.nonzero(~np.isnan(k))  # (q,) each asked (prediction, level)
        np.add.at(self.asked, (j, s[r]), 1)
        ins = m[r] <= k[r, j]
        np.add.at(self.inside, (j[ins], s[r[ins]]), 1)
        if self.gain:  # adaptive conformal inference on the log factor, one step per prediction
            target = 1.0 - np.asarray(self.levels)[j]  # (q,) the share each level may miss
            np.add.at(self.offset, (j, s[r]), self.gain * (~ins - target))

    def online(self, levels: tuple[float, ...], scale: np.ndarray) -> np.ndarray:
        """The checkpoint's factors (len(levels), 12) of levels as this session has adapted
        them (a level not yet scored: as they are)."""
        if not self.gain:
            return scale
        j = [self.levels.index(p) if p in self.levels else -1 for p in levels]
        off = np.where(np.array(j)[:, None] >= 0, self.offset[j], 0.0)  # (L, 12)
        return np.asarray(scale) * np.exp(off)

    def totals(self) -> np.ndarray:
        """(1 + 2 L, 12): matured predictions, then per level those that asked for it and
        those that missed its region; subtract two to count what matured between."""
        return np.concatenate([self.count[None], self.asked, self.asked - self.inside])

    def report(self) -> tuple[HorizonQuality, ...]:
        """Every horizon's matured predictions, ADEs (None before any) and level shares."""
        out = []
        for s in range(HORIZON):
            n = int(self.count[s])
            shares = tuple(LevelShare(p, int(a), float(i / a) if a else None) for p, a, i in zip(
                self.levels, self.asked[:, s], self.inside[:, s], strict=False))
            out.append(HorizonQuality(round(DT * (s + 1), 6), n,
                                      float(self.error[s] / n) if n else None,
                                      float(self.cv_error[s] / n) if n else None, shares))
        return tuple(out)
