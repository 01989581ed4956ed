"""One model per actor type behind one `Predictor`: `fmnet=FOLDER_OF_RUNS` routes each actor to the
model trained on its type.

    ByTypePredictor({"pedestrian": ped_model, "bicycle": bike_model}, sources={...})

`predict` / `predict_modes` split the requested ids by `context.tracks.actor_type`, call each
type's model once on its own ids (so each model still predicts its actors in one batch) and put
the rows back in the order of the request. An actor whose type has no model raises a one-line
ValueError naming the type, the actor and the models there are, before any model runs.

`sim.types.MultiModal` holds one M and one spread kind for all K actors, so the models must agree
on both (`modes`, `spread_kind`); models that differ are refused when the router is built
(ValueError naming each type's M / spread and its path). Train them with the same `--modes` /
`--spread` instead; padding with zero-probability modes would make "M" mean two things.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sim.types import HORIZON, ActorType, MultiModal, PredictionContext, predict_modes

__all__ = ["ByTypePredictor"]


def _modes_of(model) -> tuple[int, str]:
    """(M, spread kind) of a model: its own `modes` / `spread_kind`, else (1, "")."""
    return int(getattr(model, "modes", 1)), str(getattr(model, "spread_kind", "") or "")


class ByTypePredictor:
    """Routes each actor to the predictor of its actor type.

    models: {actor-type label ("pedestrian", "bicycle", ...): Predictor}, at least one.
    sources: {label: path} the models were loaded from (named in error messages); optional.
    Attributes: name (the models' shared name, or their names joined by "+"), models,
    actor_types (the labels, in `models` order), modes / spread_kind (shared by all models),
    predict_hz (the slowest model's), last_latency_s (wall seconds of the last call, all types).
    Raises ValueError for an empty `models`, an unknown type label, or models that differ in
    modes or spread kind.
    """

    def __init__(self, models: dict, *, sources: dict | None = None):
        if not models:
            raise ValueError("ByTypePredictor: needs at least one model")
        self.sources = {k: Path(v) for k, v in (sources or {}).items()}
        self.models = dict(models)
        self._by_code = {int(ActorType.from_label(label)): m for label, m in self.models.items()}
        self.actor_types = tuple(self.models)
        heads = {label: _modes_of(m) for label, m in self.models.items()}
        if len(set(heads.values())) > 1:
            what = "; ".join(f"{label}: M={h[0]}, spread={h[1] or 'none'} ({self._src(label)})"
                             for label, h in heads.items())
            raise ValueError(f"per-type models differ in their head ({what}): one prediction "
                             f"holds one M and one spread kind for all actors, so train them "
                             f"with the same --modes / --spread")
        self.modes, self.spread_kind = next(iter(heads.values()))
        names = list(dict.fromkeys(str(m.name) for m in self.models.values()))
        self.name = names[0] if len(names) == 1 else "+".join(names)
        self.predict_hz = min(float(getattr(m, "predict_hz", 10.0)) for m in self.models.values())
        self.last_latency_s = float("nan")

    def _src(self, label: str) -> str:
        return str(self.sources.get(label, "given in code"))

    def _groups(self, context: PredictionContext, ids: list) -> list[tuple[object, np.ndarray]]:
        """[(model, row indices into ids)] per actor type present, in type-code order.

        Raises KeyError for an id not in the tracks, ValueError for a type with no model."""
        types = context.tracks.actor_type[context.tracks.index_of(ids)]
        groups = []
        for code in np.unique(types):
            rows = np.flatnonzero(types == code)
            model = self._by_code.get(int(code))
            if model is None:
                have = ", ".join(f"{label}={self._src(label)}" for label in self.models)
                raise ValueError(f"no model for actor type {ActorType(int(code)).label!r} (actor "
                                 f"{ids[rows[0]]!r}); models: {have}")
            groups.append((model, rows))
        return groups

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, HORIZON, 2) float64 world-frame centroids; row i is actor_ids[i], predicted by
        its type's model. Raises ValueError for a type with no model, and what the models raise."""
        t0 = time.perf_counter()
        ids = list(actor_ids)
        out = np.zeros((len(ids), HORIZON, 2))
        for model, rows in self._groups(context, ids) if ids else []:
            out[rows] = model.predict(context, [ids[i] for i in rows])
        self.last_latency_s = time.perf_counter() - t0
        return out

    def predict_modes(self, context: PredictionContext, actor_ids) -> MultiModal:
        """`MultiModal` of the K actors (row i is actor_ids[i]) with the models' shared M and
        spread kind. Raises as `predict`."""
        t0 = time.perf_counter()
        ids = list(actor_ids)
        k, m = len(ids), self.modes
        xy, prob = np.zeros((k, m, HORIZON, 2)), np.zeros((k, m))
        spread = np.ones((k, m, HORIZON)) if self.spread_kind else None
        for model, rows in self._groups(context, ids) if ids else []:
            part = predict_modes(model, context, [ids[i] for i in rows])
            xy[rows], prob[rows] = part.xy_m, part.prob
            if spread is not None:
                spread[rows] = part.spread_m
        self.last_latency_s = time.perf_counter() - t0
        return MultiModal(xy, prob, spread, self.spread_kind)
