"""Shared data types of the harness: actor types, per-tick states, track windows, signals,
the prediction context, predictions and the `Predictor` and `World` protocols.

Everything here is a frozen dataclass of NumPy arrays (one concept, one type). Shapes, dtypes and
units are documented per field, and every type checks them in `validate()`; frames follow
docs/architecture.md: world frame = SUMO network coordinates in metres (x east, y north), heading
in radians counter-clockwise from +x, wrapped to (-pi, pi], positions are bounding-box centroids.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from sim.hdmap import HDMap
    from sim.world import WorldTick

__all__ = [
    "DT_S", "HISTORY", "HORIZON", "VRU_TYPES", "ActorType", "ActorStates", "SignalStates",
    "Tracks", "PredictionContext", "Prediction", "Predictor", "World", "is_vru", "wrap_angle",
    "sumo_angle_to_heading", "check_row_shapes", "check_fields",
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
    Invalid entries hold arbitrary finite values (0 in windows made by `sim.track_window`);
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


@dataclasses.dataclass(frozen=True)
class Prediction:
    """What a predictor said about K actors at one tick, as the planner and the scorers keep it.

    t_s: float, simulation time the prediction was issued at ("now" of its context).
    actor_ids: (K,) str (object array). actor_type: (K,) int8 ActorType. width_m: (K,) float64.
    xy_m: (K, HORIZON, 2) float64 world-frame centroids; step h is at t_s + (h+1) * DT_S.
    """

    t_s: float
    actor_ids: np.ndarray
    actor_type: np.ndarray
    width_m: np.ndarray
    xy_m: np.ndarray

    @property
    def num(self) -> int:
        return int(self.actor_ids.shape[0])

    def validate(self) -> None:
        """Raise ValueError if a field's shape or dtype is not the documented one or positions
        are not finite."""
        k = len(self.actor_ids)
        if not isinstance(self.t_s, float):
            raise ValueError(f"Prediction.t_s: expected a float, got {type(self.t_s).__name__}")
        check_fields(self, {"actor_ids": ((k,), "object"), "actor_type": ((k,), "int8"),
                            "width_m": ((k,), "float64"), "xy_m": ((k, HORIZON, 2), "float64")})
        if not np.isfinite(self.xy_m).all():
            raise ValueError("Prediction.xy_m: non-finite positions")

    @classmethod
    def empty(cls, t_s: float) -> "Prediction":
        return cls(float(t_s), np.zeros(0, dtype=object), np.zeros(0, np.int8), np.zeros(0),
                   np.zeros((0, HORIZON, 2)))


@runtime_checkable
class Predictor(Protocol):
    """Everything that predicts: FMNet, UKF rollout, constant velocity, Social-LSTM, oracle."""

    name: str

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """Predict world-frame centroids for the next HORIZON ticks.

        Returns (K, HORIZON, 2) float64 for the K requested ids (all must be valid at the current
        tick of `context.tracks`); step h is the position at t_now + (h+1) * DT_S.
        """
        ...


@runtime_checkable
class World(Protocol):
    """A running simulation that yields ground truth every 0.1 s: `sim.world.SumoWorld` and
    `sim.highway.HighwayWorld`. What `sim.generate` relies on, and nothing more.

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
