"""Start-up and restart policy of the model-based estimator: when to start a bank, when to restart.

:class:`RestartPolicy` holds the decisions that are not Kalman arithmetic:

* the start-up bank's rate hypotheses (:meth:`RestartPolicy.rate_grid`), which of them it drops on
  the way (:meth:`RestartPolicy.survivors`) and when it collapses;
* what counts as a time gap (:meth:`RestartPolicy.is_gap`);
* the per-frame consistency test of the innovation (chi-square at ``recover_p``) and the count of
  consecutive inconsistent frames that asks for a restart (:meth:`RestartPolicy.observe`).

It holds no per-run data: the counters live in the method's state dict, so chunking stays exact.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RestartPolicy", "chi2_isf"]

_CHI2: dict = {}


def chi2_isf(m: int, p: float) -> float:
    """Upper ``p`` quantile of the chi-square distribution with ``m`` degrees of freedom (cached)."""
    key = (int(m), float(p))
    v = _CHI2.get(key)
    if v is None:
        from scipy.stats import chi2
        v = _CHI2[key] = float(chi2.isf(p, m))
    return v


class RestartPolicy:
    """Start-up bank and restart decisions (see :class:`accmocap.estimate.ModelParams` for the fields).

    startup_frames : frames the start-up bank runs before it collapses to its most likely hypothesis.
    startup_rate_radps : the bank's rate hypotheses are 0 and +- this per DOF.
    recover_frames, recover_p : a restart is asked for after this many consecutive frames whose
        normalised innovation squared exceeds its chi-square level at ``recover_p`` (0: off).
    gap_frames : a time step longer than this many regular sample periods is a gap (0: off).
    prune_nats : a hypothesis of the bank whose log-likelihood falls more than this far behind the
        best one's is dropped (0: never), from the bank's ``prune_from_frame``-th frame on, the best
        two always kept (see :meth:`survivors`).
    """

    def __init__(self, startup_frames: int, startup_rate_radps: float, recover_frames: int, recover_p: float,
                 gap_frames: float, prune_nats: float = 0.0):
        self.startup_frames = int(startup_frames)
        self.startup_rate = float(startup_rate_radps)
        self.recover_frames = int(recover_frames)
        self.recover_p = float(recover_p)
        self.gap_frames = float(gap_frames)
        self.prune_nats = float(prune_nats)

    def uses_bank(self) -> bool:
        return self.startup_rate > 0 and self.startup_frames > 1

    def rate_grid(self, d: int) -> np.ndarray:
        """The bank's rate hypotheses (H, d), rad/s: all combinations of 0, -r, +r up to 81, else one
        DOF at a time."""
        r = self.startup_rate
        if 3 ** d <= 81:
            return np.array(np.meshgrid(*([[0.0, -r, r]] * d), indexing="ij")).reshape(d, -1).T
        grid = np.zeros((2 * d + 1, d))
        for k in range(d):
            grid[1 + 2 * k, k], grid[2 + 2 * k, k] = -r, r
        return grid

    prune_from_frame = 5
    """Frames a bank has seen before it prunes: over the first few the order of the hypotheses can
    still turn over by hundreds of nats (a trust case with fast motion and faults: the eventual best
    was 100 nats behind at its second frame)."""

    def survivors(self, loglik: np.ndarray, frames_seen: int | None = None):
        """The hypotheses of a bank to keep, given their log-likelihoods (H,): indices in their order,
        or None to keep them all.

        A hypothesis ``prune_nats`` behind the best has a posterior weight of at most
        ``exp(-prune_nats)`` against it (``e^-1000``: nothing in float64 beside the best's weight of
        1), so the bank's output (the best hypothesis, the weighted mixture's sd) is the same without
        it; it could only matter by overtaking the best later, gaining that many nats in the frames
        left (on the methods table's recordings the eventual winner was never more than 6 behind;
        on a trust case with faults, 100 nats at the bank's second frame: hence ``frames_seen``, the
        frames the bank has seen, and nothing pruned before ``prune_from_frame``).  The best two are kept whatever their gap, so a bank stays a bank (two or
        more hypotheses) until it collapses."""
        if self.prune_nats <= 0 or len(loglik) <= 2:
            return None
        if frames_seen is not None and frames_seen < self.prune_from_frame:
            return None
        keep = loglik >= loglik.max() - self.prune_nats
        if keep.all():
            return None
        if keep.sum() < 2:
            keep[np.argsort(-loglik, kind="stable")[:2]] = True
        return np.nonzero(keep)[0]

    def collapses(self, frames_since_start: int) -> bool:
        """Does a bank that has seen this many frames collapse now?"""
        return frames_since_start >= self.startup_frames

    def is_gap(self, dt: float, dt_regular: float | None) -> bool:
        return self.gap_frames > 0 and dt_regular is not None and dt > self.gap_frames * dt_regular

    def observe(self, nis: float, m: int, bad: int):
        """One frame's consistency: ``(inconsistent, bad, restart_pending)`` given the frame's
        normalised innovation squared ``nis`` (not divided by m) over ``m`` measurements and the
        count ``bad`` of inconsistent frames before it."""
        if self.recover_frames <= 0:
            return False, bad, False
        inconsistent = float(nis) > chi2_isf(m, self.recover_p)
        bad = bad + 1 if inconsistent else 0
        return inconsistent, bad, bad >= self.recover_frames
