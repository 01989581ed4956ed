"""Scores of `metrics.figure6.run`: both bicycle models on every red-onset case, the summary over
all cases with paired 95 % intervals, and the sentences computed from those intervals.

Per case (`CaseScores`, at its red-onset frame): the tracked and true positions, the true 6-s
future, the full model's, the no-TL model's and the full model's prediction on the
counterfactual input in which the light stayed green (`score_cases`). `summarize` gives means
(with n) and paired differences (`metrics.scoring.displacement.cluster_bootstrap_ci`, resampling
bicyclists); `interval_sentence` turns an interval into a sentence. No randomness except the
bootstrap's seed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from metrics.scoring.displacement import interval_side
from sim.types import DT_S

__all__ = ["STOP_SPEED_MPS", "MIN_ACTORS_FOR_INTERVAL", "CaseScores", "score_cases", "concat_scores", "shown_green",
           "interval_sentence", "summarize", "PAPER_FIGURE6", "paper_verdict"]

STOP_SPEED_MPS = 0.5  # a true future whose speed drops below this "stops"
MIN_ACTORS_FOR_INTERVAL = 5  # fewer bicyclists: no bootstrap interval (it would be degenerate)


@dataclasses.dataclass(frozen=True)
class CaseScores:
    """Both models on C cases at their red-onset frames. shard, actor_id, tls_id, lane_id: (C,)
    str (object); link_index: (C,) int32 the case's signal; frame: (C,) int64; distance_m: (C,)
    true distance to the stop line (m); now_xy_m: (C, 2) tracked position at the frame;
    gt_now_xy_m: (C, 2) true position; gt_xy_m, full_xy_m, no_tl_xy_m: (C, 60, 2) world metres (truth complete: every case is a full sample);
    full_green_xy_m: (C, 60, 2) the full model on the same input with the links of the case's
    traffic light that turned red shown green ('G'): does the model read the light at all;
    travel_*_m: (C,) 6-s displacement (m) of the truth / each prediction; ade_*_m, fde_*_m: (C,)
    per-case errors (m); gap_m: (C,) mean distance between the two predictions (m);
    min_speed_gt_mps: (C,) the truth's lowest speed over the 6 s."""

    shard: np.ndarray
    actor_id: np.ndarray
    tls_id: np.ndarray
    link_index: np.ndarray
    lane_id: np.ndarray
    frame: np.ndarray
    distance_m: np.ndarray
    now_xy_m: np.ndarray
    gt_now_xy_m: np.ndarray
    gt_xy_m: np.ndarray
    full_xy_m: np.ndarray
    no_tl_xy_m: np.ndarray
    full_green_xy_m: np.ndarray

    @property
    def num(self) -> int:
        return int(self.frame.shape[0])

    @property
    def travel_gt_m(self) -> np.ndarray:
        return np.linalg.norm(self.gt_xy_m[:, -1] - self.gt_now_xy_m, axis=1)

    @property
    def travel_full_m(self) -> np.ndarray:
        return np.linalg.norm(self.full_xy_m[:, -1] - self.now_xy_m, axis=1)

    @property
    def travel_full_green_m(self) -> np.ndarray:
        return np.linalg.norm(self.full_green_xy_m[:, -1] - self.now_xy_m, axis=1)

    @property
    def travel_no_tl_m(self) -> np.ndarray:
        return np.linalg.norm(self.no_tl_xy_m[:, -1] - self.now_xy_m, axis=1)

    def _err(self, xy: np.ndarray) -> np.ndarray:
        return np.linalg.norm(xy - self.gt_xy_m, axis=-1)  # (C, 60)

    @property
    def ade_full_m(self) -> np.ndarray:
        return self._err(self.full_xy_m).mean(axis=1)

    @property
    def ade_no_tl_m(self) -> np.ndarray:
        return self._err(self.no_tl_xy_m).mean(axis=1)

    @property
    def fde_full_m(self) -> np.ndarray:
        return self._err(self.full_xy_m)[:, -1]

    @property
    def fde_no_tl_m(self) -> np.ndarray:
        return self._err(self.no_tl_xy_m)[:, -1]

    @property
    def min_speed_gt_mps(self) -> np.ndarray:
        """(C,) lowest true speed over the 6 s (m/s, from consecutive true positions)."""
        xy = np.concatenate([self.gt_now_xy_m[:, None], self.gt_xy_m], axis=1)
        return (np.linalg.norm(np.diff(xy, axis=1), axis=-1) / DT_S).min(axis=1)

    @property
    def gap_m(self) -> np.ndarray:
        return np.linalg.norm(self.full_xy_m - self.no_tl_xy_m, axis=-1).mean(axis=1)

    @property
    def cluster(self) -> np.ndarray:
        """(C,) "SHARD/ACTOR" labels (`metrics.scoring.bootstrap.actor_keys`): the bootstrap
        resamples actors."""
        from metrics.scoring.bootstrap import actor_keys

        return actor_keys(self.shard, self.actor_id)


def shown_green(ctx, prev, tls_id: str):
    """`ctx` with every link of signal `tls_id` that turned red at this tick (red now, not red
    in `prev`, the SignalStates of the tick before) set to 'G': the counterfactual input in
    which the light stayed green."""
    from predictor.raster.palette import signal_class

    sig = ctx.signals
    was = prev.as_dict()
    before = signal_class(np.array([was.get((t, int(i)), "") for t, i in
                                    zip(sig.tls_id, sig.link_index)], dtype="<U1"))
    turned = (sig.tls_id == tls_id) & (signal_class(sig.state) == 0) & (before != 0) & (before >= 0)
    state = np.where(turned, "G", sig.state).astype("<U1")
    return dataclasses.replace(ctx, signals=dataclasses.replace(sig, state=state))


def score_cases(shard, cases, full, no_tl) -> CaseScores:
    """Both predictors on every case (at least one) of one shard (`RedOnsetCases`) at its
    frame; raises ValueError for a case without its full future (cases are samples: never)."""
    parts = []
    for frame in np.unique(cases.frame):
        sel = np.flatnonzero(cases.frame == frame)
        ids = list(cases.actor_id[sel])
        ctx = shard.context(int(frame))
        gt, valid = shard.future(int(frame), ids)
        if not valid.all():
            raise ValueError(f"{shard.name} frame {frame}: a case without a full 6 s future")
        truth = shard.ground_truth(int(frame))
        pos = {a: k for k, a in enumerate(truth.actor_ids)}
        prev = shard.signals_at(int(frame) - 1)
        green = np.concatenate([full.predict(shown_green(ctx, prev, cases.tls_id[k]), [a])
                                for k, a in zip(sel, ids)])
        parts.append((sel, ctx.tracks.xy_m[-1, ctx.tracks.index_of(ids)],
                      truth.xy_m[[pos[a] for a in ids]], gt, full.predict(ctx, ids),
                      no_tl.predict(ctx, ids), green))
    order = np.concatenate([p[0] for p in parts])
    cat = [np.concatenate([p[i] for p in parts]) for i in range(1, 7)]
    inv = np.argsort(order, kind="stable")
    return CaseScores(np.full(cases.num, shard.name, dtype=object), cases.actor_id,
                      cases.tls_id, cases.link_index, cases.lane_id, cases.frame,
                      cases.distance_m, *(c[inv] for c in cat))


def concat_scores(scores: list[CaseScores]) -> CaseScores:
    return CaseScores(*(np.concatenate([getattr(s, f.name) for s in scores])
                        for f in dataclasses.fields(CaseScores)))


def interval_sentence(what: str, mean: float, lo: float, hi: float, *, a: str = "the full model",
                      b: str = "the no-traffic-light model") -> str:
    """A sentence about the paired difference `what`(a) - `what`(b) (m) from its 95 % interval
    [lo, hi]: lower / higher when the interval lies below / above 0, else unresolved; no claim
    when there is no interval (nan: too few bicyclists)."""
    side = interval_side(lo, hi)
    if side is None:
        return (f"No interval for {what} ({a} - {b}): fewer than {MIN_ACTORS_FOR_INTERVAL} "
                f"bicyclists (mean {mean:+.2f} m).")
    if side < 0:
        return (f"{what} is lower for {a} than for {b} by {-mean:.2f} m: the 95 % interval "
                f"[{lo:+.2f}, {hi:+.2f}] m lies below 0.")
    if side > 0:
        return (f"{what} is higher for {a} than for {b} by {mean:.2f} m: the 95 % interval "
                f"[{lo:+.2f}, {hi:+.2f}] m lies above 0.")
    return (f"No difference in {what} between {a} and {b} is resolved at this n: the 95 % "
            f"interval [{lo:+.2f}, {hi:+.2f}] m contains 0 (mean {mean:+.2f} m).")


def summarize(s: CaseScores, *, seed: int) -> dict:
    """Means and paired intervals over all cases and the stop / pass subsets (see module doc)."""
    from metrics.scoring.displacement import cluster_bootstrap_ci

    def ci(values, clusters):
        if len(set(clusters)) < MIN_ACTORS_FOR_INTERVAL:
            return float("nan"), float("nan")
        return cluster_bootstrap_ci(values, clusters, seed=seed)

    stopped = s.min_speed_gt_mps < STOP_SPEED_MPS
    out = {}
    for name, m in (("all", np.ones(s.num, bool)), ("truth stops within 6 s", stopped),
                    ("truth keeps moving", ~stopped)):
        row = {"n": int(m.sum()), "actors": int(len(set(s.cluster[m])))}
        for key in ("travel_gt_m", "travel_full_m", "travel_no_tl_m", "travel_full_green_m",
                    "ade_full_m",
                    "ade_no_tl_m", "fde_full_m", "fde_no_tl_m", "distance_m"):
            row[key] = float(getattr(s, key)[m].mean()) if m.any() else float("nan")
        for metric in ("ade", "fde"):
            d = getattr(s, f"{metric}_full_m")[m] - getattr(s, f"{metric}_no_tl_m")[m]
            lo, hi = ci(d, s.cluster[m])
            row[f"d_{metric}_m"] = (float(d.mean()) if m.any() else float("nan"), lo, hi)
        d = s.travel_full_m[m] - s.travel_full_green_m[m]
        lo, hi = ci(d, s.cluster[m])
        row["d_red_green_m"] = (float(d.mean()) if m.any() else float("nan"), lo, hi)
        d = s.travel_full_m[m] - s.travel_no_tl_m[m]  # the light's effect on predicted motion
        lo, hi = ci(d, s.cluster[m])
        row["d_travel_m"] = (float(d.mean()) if m.any() else float("nan"), lo, hi)
        out[name] = row
    return out


PAPER_FIGURE6 = ("the paper's Figure 6 (Sec. IV-B): shown the light, the full model's predicted path "
                 "turns from crossing into not crossing, and the truth did not cross")


def paper_verdict(summary: dict) -> str:
    """The computed verdict against the paper's Figure 6: for the riders who truly stop
    ("truth stops within 6 s" of `summarize`), the paper's direction is less predicted motion
    from the full model than from the no-traffic-light model. Agrees when the paired interval of
    full - no-TL 6-s displacement lies below 0, the opposite (disagrees) above 0, else
    inconclusive; no verdict without an interval."""
    mean, lo, hi = summary["truth stops within 6 s"]["d_travel_m"]
    side = interval_side(lo, hi)
    where = (f"for riders who truly stop, full - no-TL predicted 6-s displacement {mean:+.2f} m "
             f"[{lo:+.2f}, {hi:+.2f}]")
    if side is None:
        return f"Against {PAPER_FIGURE6}: no verdict (too few bicyclists), mean {mean:+.2f} m."
    word = {-1: "**agrees**: the full model predicts less motion than the no-light model",
            1: "**disagrees**, the opposite: the full model predicts more motion than the "
               "no-light model", 0: "**inconclusive**: the interval contains 0"}[side]
    return f"Against {PAPER_FIGURE6}: {word} ({where} m)."
