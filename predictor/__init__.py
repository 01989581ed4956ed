"""Predictors: the rasterizer, the raster models (FMNet and the compared backbones), training,
the baselines (UKF rollout, constant velocity, Social-LSTM, oracle) and the registry that builds
any of them from a spec such as "cv" or "fmnet=RUN_DIR".

Submodules load on use (torch is heavy): `from predictor.predictors import make_predictor`.
"""

__all__ = [
    "baselines",
    "data",
    "fmnet_predictor",
    "models",
    "raster",
    "registry",
    "train",
]
