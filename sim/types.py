"""Shared data types of the harness: actor types, per-tick states, track windows, signals,
the prediction context, predictions and the `Predictor` and `World` protocols.

Everything here is a frozen dataclass of NumPy arrays (one concept, one type). Shapes, dtypes and
units are documented per field, and every type checks them in `validate()`; frames follow
docs/architecture.md: world frame = SUMO network coordinates in metres (x east, y north), heading
in radians counter-clockwise from +x, wrapped to (-pi, pi], positions are bounding-box centroids.

Length: over 400 lines, because the types every layer shares (and the one `predict_modes`
adapter of the multimodal protocol) are kept in one module so that each has exactly one home.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from sim.hdmap import HDMap
    from sim.world.sumo import WorldTick

__all__ = [
    "DT_S", "HISTORY", "HORIZON", "VRU_TYPES", "ActorType", "ActorStates", "SignalStates",
    "Tracks", "PredictionContext", "MultiModal", "SPREAD_KINDS", "Prediction", "Predictor",
    "World", "is_vru", "wrap_angle", "sumo_angle_to_heading", "check_row_shapes", "check_fields",
    "predict_modes",
]

DT_S = 0.1  # tracker and prediction period (10 Hz)
HORIZON = 60  # predicted steps (6 s)
HISTORY = 10  # past steps kept besides the current one (1 s)


class ActorType(enum.IntEnum):
    """The one actor-type enum. Stored as int8 in arrays, as its lower-case name in files."""

    PEDESTRIAN = 0
    BICYCLE = 1
    VEHICLE = 2
    EGO = 3

    @property
    def label(self) -> str:
        """Lower-case name used in files and tables (`pedestrian`, `bicycle`, ...)."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "ActorType":
        """Parse a lower-case label; raises ValueError naming the valid labels."""
        try:
            return cls[label.upper()]
        except KeyError:
            valid = ", ".join(t.label for t in cls)
            raise ValueError(f"unknown actor type {label!r} (valid: {valid})") from None


VRU_TYPES = (ActorType.PEDESTRIAN, ActorType.BICYCLE)


def is_vru(actor_type) -> np.ndarray:
    """(N,) bool: True where an int8 ActorType array holds a pedestrian or a bicycle."""
    return np.isin(np.asarray(actor_type), [int(t) for t in VRU_TYPES])


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    a = np.mod(np.asarray(angle_rad, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(a == -np.pi, np.pi, a)


def sumo_angle_to_heading(angle_deg: np.ndarray | float) -> np.ndarray:
    """SUMO's angle (degrees clockwise from north) -> heading (radians CCW from +x, wrapped)."""
    return wrap_angle(np.deg2rad(90.0 - np.asarray(angle_deg, dtype=np.float64)))


def check_row_shapes(obj, *, vector_fields: tuple[str, ...]) -> None:
    """Check a per-actor dataclass of arrays: every field is (N,) except `vector_fields`, which
    are (N, 2), with N = len(obj.actor_ids). Raises ValueError naming the class and field."""
    n = int(obj.actor_ids.shape[0])
    for f in dataclasses.fields(obj):
        a = getattr(obj, f.name)
        want = (n, 2) if f.name in vector_fields else (n,)
        if a.shape != want:
            raise ValueError(f"{type(obj).__name__}.{f.name}: shape {a.shape}, expected {want}")


def check_fields(obj, spec: dict[str, tuple[tuple[int, ...], str]]) -> None:
    """Check named array fields of `obj` against {field: (shape, dtype)}; dtype is a NumPy dtype
    string ("float64", "int8", "bool", "object") or "str" for any fixed-width unicode.
    Raises ValueError naming the class, the field and what it holds instead."""
    cls = type(obj).__name__
    for name, (shape, dtype) in spec.items():
        a = getattr(obj, name)
        if not isinstance(a, np.ndarray):
            raise ValueError(f"{cls}.{name}: expected a NumPy array, got {type(a).__name__}")
        if a.shape != shape:
            raise ValueError(f"{cls}.{name}: shape {a.shape}, expected {shape}")
        ok = a.dtype.kind == "U" if dtype == "str" else a.dtype == np.dtype(dtype)
        if not ok:
            raise ValueError(f"{cls}.{name}: dtype {a.dtype}, expected {dtype}")


@dataclasses.dataclass(frozen=True)
class ActorStates:
    """Ground-truth states of all actors at one tick (N actors).

    actor_ids: (N,) str (object array) SUMO ids.
    actor_type: (N,) int8 ActorType.
    xy_m: (N, 2) float64 centroid, world frame.
    heading_rad: (N,) float64.
    speed_mps: (N,) float64.
    length_m, width_m: (N,) float64 bounding box size.
    """

    actor_ids: np.ndarray
    actor_type: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray
    speed_mps: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray

    @property
    def num(self) -> int:
        return int(self.actor_ids.shape[0])

    @property
    def is_vru(self) -> np.ndarray:
        """(N,) bool: pedestrians and bicycles."""
        return is_vru(self.actor_type)

    def select(self, mask) -> "ActorStates":
        """The actors where `mask` ((N,) bool or an index array) is set, in order."""
        return dataclasses.replace(self, **{f.name: getattr(self, f.name)[mask]
                                            for f in dataclasses.fields(self)})

    @property
    def box_corners(self) -> np.ndarray:
        """(N, 4, 2) float64 world corners of each box (sim.geometry.box_corners order)."""
        from sim.geometry import box_corners

        return box_corners(self.xy_m, self.heading_rad, self.length_m, self.width_m)

    def validate(self) -> None:
        """Raise ValueError if a field's shape or dtype is not the documented one."""
        n = len(self.actor_ids)
        spec = {"actor_ids": ((n,), "object"), "actor_type": ((n,), "int8"),
                "xy_m": ((n, 2), "float64")}
        spec.update({k: ((n,), "float64") for k in ("heading_rad", "speed_mps", "length_m",
                                                    "width_m")})
        check_fields(self, spec)

    @classmethod
    def empty(cls) -> "ActorStates":
        z = np.zeros(0)
        return cls(np.zeros(0, dtype=object), np.zeros(0, np.int8), np.zeros((0, 2)), z, z, z, z)


@dataclasses.dataclass(frozen=True)
class SignalStates:
    """Signal state per controlled TLS link at one tick (L links).

    tls_id: (L,) str (object array); link_index: (L,) int32 index into the TLS state string;
    state: (L,) '<U1' SUMO signal character ('r', 'y', 'g', 'G', 'o', 'O', 's', 'u').
    """

    tls_id: np.ndarray
    link_index: np.ndarray
    state: np.ndarray

    @property
    def num(self) -> int:
        return int(self.tls_id.shape[0])

    def validate(self) -> None:
        """Raise ValueError if a field's shape or dtype is not the documented one."""
        n = len(self.tls_id)
        check_fields(self, {"tls_id": ((n,), "object"), "link_index": ((n,), "int32"),
                            "state": ((n,), "str")})

    def as_dict(self) -> dict[tuple[str, int], str]:
        """{(tls_id, link_index): state char}."""
        return {(t, int(i)): s for t, i, s in zip(self.tls_id, self.link_index, self.state)}

    @classmethod
    def empty(cls) -> "SignalStates":
        return cls(np.zeros(0, dtype=object), np.zeros(0, np.int32), np.zeros(0, "<U1"))


@dataclasses.dataclass(frozen=True)
class Tracks:
    """A time-major window of tracked actor states, T ticks x N actors; index T-1 is "now".

    actor_ids: (N,) str (object array). actor_type: (N,) int8 ActorType.
    length_m, width_m: (N,) float64.
    t_s: (T,) float64 simulation time of each tick.
    valid: (T, N) bool, True where the tracker has a track for the actor at that tick.
    xy_m: (T, N, 2) float64 tracked centroid, world frame.
    vel_mps: (T, N, 2) float64 world-frame velocity.
    acc_mps2: (T, N, 2) float64 world-frame acceleration.
    heading_rad: (T, N) float64. heading_rate_rps: (T, N) float64.
    Invalid entries hold arbitrary finite values (0 in windows made by `sim.tracking.track_window`);
    always read them with `valid`.
    """

    actor_ids: np.ndarray
    actor_type: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    t_s: np.ndarray
    valid: np.ndarray
    xy_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray
    heading_rad: np.ndarray
    heading_rate_rps: np.ndarray

    @property
    def num_actors(self) -> int:
        return int(self.actor_ids.shape[0])

    @property
    def num_ticks(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def is_vru(self) -> np.ndarray:
        """(N,) bool: pedestrians and bicycles."""
        return is_vru(self.actor_type)

    def index_of(self, actor_ids) -> np.ndarray:
        """(K,) int64 column indices of the given ids; raises KeyError for an unknown id."""
        lookup = {a: i for i, a in enumerate(self.actor_ids)}
        try:
            return np.array([lookup[a] for a in actor_ids], dtype=np.int64)
        except KeyError as e:
            raise KeyError(f"actor {e.args[0]!r} not in tracks") from None

    # The current tick ("now", index T-1) of the window, per actor.
    @property
    def valid_now(self) -> np.ndarray:
        """(N,) bool: tracked at the current tick."""
        return self.valid[-1]

    @property
    def xy_now_m(self) -> np.ndarray:
        """(N, 2) float64 centroids at the current tick."""
        return self.xy_m[-1]

    @property
    def vel_now_mps(self) -> np.ndarray:
        """(N, 2) float64 world-frame velocities at the current tick."""
        return self.vel_mps[-1]

    @property
    def heading_now_rad(self) -> np.ndarray:
        """(N,) float64 headings at the current tick."""
        return self.heading_rad[-1]

    @property
    def t_now_s(self) -> float:
        """Simulation time of the current tick (s)."""
        return float(self.t_s[-1])

    @property
    def box_corners(self) -> np.ndarray:
        """(T, N, 4, 2) float64 world corners of every tracked box (sim.geometry.box_corners);
        invalid entries are corners of arbitrary values, read them with `valid`."""
        from sim.geometry import box_corners

        return box_corners(self.xy_m, self.heading_rad, self.length_m, self.width_m)

    def validate(self) -> None:
        """Raise ValueError if a field's shape or dtype is not the documented one."""
        t, n = len(self.t_s), len(self.actor_ids)
        f64 = "float64"
        check_fields(self, {
            "actor_ids": ((n,), "object"), "actor_type": ((n,), "int8"), "length_m": ((n,), f64),
            "width_m": ((n,), f64), "t_s": ((t,), f64), "valid": ((t, n), "bool"),
            "xy_m": ((t, n, 2), f64), "vel_mps": ((t, n, 2), f64), "acc_mps2": ((t, n, 2), f64),
            "heading_rad": ((t, n), f64), "heading_rate_rps": ((t, n), f64)})


@dataclasses.dataclass(frozen=True)
class PredictionContext:
    """What a predictor may see at one tick: the static map, tracked history up to and including
    the current tick (at least HISTORY+1 ticks where available) and the current signal states."""

    hdmap: "HDMap"
    tracks: Tracks
    signals: SignalStates

    def validate(self) -> None:
        """Raise ValueError if the map, the tracks or the signals are malformed (each one's own
        `validate`)."""
        self.hdmap.validate()
        self.tracks.validate()
        self.signals.validate()


SPREAD_KINDS = ("laplace", "gaussian")  # the per-point spread distributions (MultiModal)
_PROB_TOL = 1e-6  # |sum of mode probabilities - 1| allowed


@dataclasses.dataclass(frozen=True)
class MultiModal:
    """M hypotheses per actor for K actors, world frame: what `predict_modes` returns.

    xy_m: (K, M, HORIZON, 2) float64 centroids of each mode; step h is at t_now + (h+1) * DT_S.
    prob: (K, M) float64 mode probabilities, each >= 0, each row summing to 1 (within 1e-6).
    spread_m: (K, M, HORIZON) float64 > 0 per-point scale in metres, or None (no spread). It is
        isotropic, so it is the same in any frame: for spread_kind "gaussian" each axis is
        N(mean, spread^2); for "laplace" the point is a radial 2-D Laplace with density
        exp(-|x - mean| / b) / (2 pi b^2), b = spread (mean distance 2 b).
    spread_kind: "" when spread_m is None, else one of SPREAD_KINDS.
    A unimodal predictor is M = 1 with prob 1 (`MultiModal.unimodal`).
    """

    xy_m: np.ndarray
    prob: np.ndarray
    spread_m: np.ndarray | None = None
    spread_kind: str = ""

    @property
    def num(self) -> int:
        return int(self.xy_m.shape[0])

    @property
    def num_modes(self) -> int:
        return int(self.xy_m.shape[1])

    @property
    def best_mode(self) -> np.ndarray:
        """(K,) int64 index of each actor's most likely mode (the first one on a tie)."""
        return np.argmax(self.prob, axis=1) if self.num else np.zeros(0, np.int64)

    @property
    def most_likely_xy_m(self) -> np.ndarray:
        """(K, HORIZON, 2) float64 the most likely mode of each actor (the unimodal answer)."""
        return self.xy_m[np.arange(self.num), self.best_mode]

    def validate(self) -> None:
        """Raise ValueError (naming the field) for a wrong shape or dtype, non-finite values,
        probabilities that are negative or do not sum to 1, or a spread that is not > 0."""
        if not isinstance(self.xy_m, np.ndarray) or self.xy_m.ndim != 4:
            shape = getattr(self.xy_m, "shape", None)
            raise ValueError(f"MultiModal.xy_m: shape {shape}, expected (K, M, {HORIZON}, 2)")
        k, m = self.xy_m.shape[:2]
        if m < 1:
            raise ValueError("MultiModal.xy_m: needs at least one mode (M >= 1)")
        spec = {"xy_m": ((k, m, HORIZON, 2), "float64"), "prob": ((k, m), "float64")}
        if self.spread_m is not None:
            spec["spread_m"] = ((k, m, HORIZON), "float64")
        check_fields(self, spec)
        if not np.isfinite(self.xy_m).all():
            raise ValueError("MultiModal.xy_m: non-finite positions")
        if not np.isfinite(self.prob).all() or (self.prob < 0).any():
            raise ValueError("MultiModal.prob: probabilities must be finite and >= 0")
        if k and np.abs(self.prob.sum(axis=1) - 1.0).max() > _PROB_TOL:
            worst = float(np.abs(self.prob.sum(axis=1) - 1.0).max())
            raise ValueError(f"MultiModal.prob: rows must sum to 1 (off by up to {worst:.3g})")
        if self.spread_m is None:
            if self.spread_kind:
                raise ValueError(f"MultiModal.spread_kind: {self.spread_kind!r} without spread_m")
            return
        if self.spread_kind not in SPREAD_KINDS:
            raise ValueError(f"MultiModal.spread_kind: {self.spread_kind!r} (valid: "
                             f"{', '.join(SPREAD_KINDS)})")
        if not (np.isfinite(self.spread_m).all() and (self.spread_m > 0).all()):
            raise ValueError("MultiModal.spread_m: spreads must be finite and > 0")

    @classmethod
    def unimodal(cls, xy_m) -> "MultiModal":
        """M = 1 with probability 1 around (K, HORIZON, 2) positions (not validated here)."""
        xy = np.asarray(xy_m, dtype=np.float64)
        return cls(xy[:, None], np.ones((xy.shape[0], 1)))

    @classmethod
    def empty(cls) -> "MultiModal":
        return cls(np.zeros((0, 1, HORIZON, 2)), np.zeros((0, 1)))


@dataclasses.dataclass(frozen=True)
class Prediction:
    """What a predictor said about K actors at one tick, as the planner and the scorers keep it.

    t_s: float, simulation time the prediction was issued at ("now" of its context).
    actor_ids: (K,) str (object array). actor_type: (K,) int8 ActorType. width_m: (K,) float64.
    xy_m: (K, HORIZON, 2) float64 world-frame centroids; step h is at t_s + (h+1) * DT_S. With
        `modes` it is the most likely mode of each actor.
    modes: MultiModal of the same K actors, or None (a unimodal prediction: xy_m is all there is).
    """

    t_s: float
    actor_ids: np.ndarray
    actor_type: np.ndarray
    width_m: np.ndarray
    xy_m: np.ndarray
    modes: MultiModal | None = None

    @property
    def num(self) -> int:
        return int(self.actor_ids.shape[0])

    def multimodal(self) -> MultiModal:
        """`modes`, or xy_m as one mode of probability 1 when the prediction has none."""
        return self.modes if self.modes is not None else MultiModal.unimodal(self.xy_m)

    def validate(self) -> None:
        """Raise ValueError if a field's shape or dtype is not the documented one, positions
        are not finite, or `modes` is malformed / about other actors / disagrees with xy_m."""
        k = len(self.actor_ids)
        if not isinstance(self.t_s, float):
            raise ValueError(f"Prediction.t_s: expected a float, got {type(self.t_s).__name__}")
        check_fields(self, {"actor_ids": ((k,), "object"), "actor_type": ((k,), "int8"),
                            "width_m": ((k,), "float64"), "xy_m": ((k, HORIZON, 2), "float64")})
        if not np.isfinite(self.xy_m).all():
            raise ValueError("Prediction.xy_m: non-finite positions")
        if self.modes is not None:
            self.modes.validate()
            if self.modes.num != k:
                raise ValueError(f"Prediction.modes: {self.modes.num} actors, expected {k}")
            if not np.array_equal(self.modes.most_likely_xy_m, self.xy_m):
                raise ValueError("Prediction.xy_m: must be the most likely mode of `modes`")

    @classmethod
    def from_modes(cls, t_s: float, actor_ids, actor_type, width_m,
                   modes: MultiModal) -> "Prediction":
        """A Prediction whose xy_m is the most likely mode of `modes` (M = 1 keeps no modes)."""
        keep = modes if (modes.num_modes > 1 or modes.spread_m is not None) else None
        return cls(float(t_s), actor_ids, actor_type, width_m, modes.most_likely_xy_m, keep)

    @classmethod
    def empty(cls, t_s: float) -> "Prediction":
        return cls(float(t_s), np.zeros(0, dtype=object), np.zeros(0, np.int8), np.zeros(0),
                   np.zeros((0, HORIZON, 2)))


@runtime_checkable
class Predictor(Protocol):
    """Everything that predicts: FMNet, UKF rollout, constant velocity, Social-LSTM, oracle.

    A multimodal predictor also has `predict_modes(context, actor_ids) -> MultiModal` (M modes
    with probabilities and optionally a spread); callers reach both kinds through the module
    function `predict_modes`, which turns a `predict`-only predictor into M = 1.
    """

    name: str

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """Predict world-frame centroids for the next HORIZON ticks.

        Returns (K, HORIZON, 2) float64 for the K requested ids (all must be valid at the current
        tick of `context.tracks`); step h is the position at t_now + (h+1) * DT_S. A multimodal
        predictor returns its most likely mode here.
        """
        ...


def predict_modes(predictor, context: PredictionContext, actor_ids) -> MultiModal:
    """The one adapter from any Predictor to modes: its own `predict_modes` when it has one,
    else its `predict` as M = 1. The result is validated, and must be about len(actor_ids)
    actors; raises ValueError (naming the predictor) otherwise."""
    ids = list(actor_ids)
    name = getattr(predictor, "name", type(predictor).__name__)
    own = getattr(predictor, "predict_modes", None)
    if callable(own):
        out = own(context, ids)
        if not isinstance(out, MultiModal):
            raise ValueError(f"predictor {name!r}: predict_modes returned "
                             f"{type(out).__name__}, expected sim.types.MultiModal")
    else:
        xy = np.asarray(predictor.predict(context, ids), dtype=np.float64)
        if xy.shape != (len(ids), HORIZON, 2):
            raise ValueError(f"predictor {name!r}: predict returned shape {xy.shape}, expected "
                             f"({len(ids)}, {HORIZON}, 2)")
        out = MultiModal.unimodal(xy)
    try:
        out.validate()
    except ValueError as e:
        raise ValueError(f"predictor {name!r}: {e}") from None
    if out.num != len(ids):
        raise ValueError(f"predictor {name!r}: {out.num} predictions for {len(ids)} actors")
    return out


@runtime_checkable
class World(Protocol):
    """A running simulation that yields ground truth every 0.1 s: `sim.world.sumo.SumoWorld` and
    `sim.world.highway.HighwayWorld`. What `sim.generate` relies on, and nothing more.

    frame: int, frame number of the last tick (-1 before the first step).
    teleports: int, actors the simulator teleported so far (SUMO jams; 0 where there are none).
    collisions: int, actors the world removed after a crash so far (0 where the simulator
    resolves collisions itself).
    """

    frame: int
    teleports: int
    collisions: int

    @property
    def t_s(self) -> float:
        """Simulation time of the last tick (s)."""
        ...

    def step(self) -> "WorldTick":
        """Advance one 0.1 s tick and return its ground truth."""
        ...

    def is_finished(self) -> bool:
        """True when the world will not produce any more actors."""
        ...

    def close(self) -> None:
        """End the simulation (idempotent)."""
        ...

    def __enter__(self) -> "World":
        ...

    def __exit__(self, *exc) -> None:
        ...
