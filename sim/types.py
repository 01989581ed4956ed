"""Shared data types of the harness: actor types, per-tick states, track windows, signals,
the prediction context and the `Predictor` protocol.

Everything here is a frozen dataclass of NumPy arrays (one concept, one type). Shapes, dtypes and
units are documented per field; frames follow docs/DESIGN conventions: world frame = SUMO network
coordinates in metres (x east, y north), heading in radians counter-clockwise from +x, wrapped to
(-pi, pi], positions are bounding-box centroids.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from sim.hdmap import HDMap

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

    def validate(self) -> None:
        """Raise ValueError if shapes disagree."""
        check_row_shapes(self, vector_fields=("xy_m",))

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
    Invalid entries hold arbitrary finite values; always read them with `valid`.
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

    def validate(self) -> None:
        """Raise ValueError if shapes disagree."""
        t, n = self.num_ticks, self.num_actors
        want = {"actor_type": (n,), "length_m": (n,), "width_m": (n,), "valid": (t, n),
                "xy_m": (t, n, 2), "vel_mps": (t, n, 2), "acc_mps2": (t, n, 2),
                "heading_rad": (t, n), "heading_rate_rps": (t, n)}
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"Tracks.{name}: shape {getattr(self, name).shape}, expected {shape}")


@dataclasses.dataclass(frozen=True)
class PredictionContext:
    """What a predictor may see at one tick: the static map, tracked history up to and including
    the current tick (at least HISTORY+1 ticks where available) and the current signal states."""

    hdmap: "HDMap"
    tracks: Tracks
    signals: SignalStates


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
        """Raise ValueError if shapes disagree or positions are not finite."""
        k = self.num
        for name, want in (("actor_type", (k,)), ("width_m", (k,)), ("xy_m", (k, HORIZON, 2))):
            if getattr(self, name).shape != want:
                raise ValueError(f"Prediction.{name}: shape {getattr(self, name).shape}, "
                                 f"expected {want}")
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
