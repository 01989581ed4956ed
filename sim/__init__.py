"""The simulated world: scenarios, SUMO / highway-env worlds, the HD map, the synthetic tracker,
dataset shards, the closed-loop env and ego planner, Rerun logging. Imports nothing from
`predictor` or `metrics`; predictors are seen only through `sim.types.Predictor`.

Submodules are imported on use (`from sim.world.sumo import SumoWorld`); this package exports the
shared types only, so importing it stays cheap.
"""

from sim.types import (
    DT_S,
    HISTORY,
    HORIZON,
    VRU_TYPES,
    ActorStates,
    ActorType,
    MultiModal,
    Prediction,
    PredictionContext,
    Predictor,
    SignalStates,
    Tracks,
    World,
)

__all__ = [
    "DT_S",
    "HISTORY",
    "HORIZON",
    "VRU_TYPES",
    "ActorStates",
    "ActorType",
    "MultiModal",
    "Prediction",
    "PredictionContext",
    "Predictor",
    "SignalStates",
    "Tracks",
    "World",
]
