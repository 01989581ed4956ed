"""Baseline predictors: "cv", "ukf", "oracle" and "social_lstm" of `predictor.predictors.FACTORIES`.
Social-LSTM (and so torch) is imported only when it is used."""

from predictor.baselines.cv import ConstantVelocityPredictor
from predictor.baselines.oracle import OraclePredictor
from predictor.baselines.ukf_rollout import UKFRolloutPredictor

__all__ = [
    "ConstantVelocityPredictor",
    "OraclePredictor",
    "SocialLSTMPredictor",
    "UKFRolloutPredictor",
]


def __getattr__(name: str):
    if name == "SocialLSTMPredictor":
        from predictor.baselines.social_lstm import SocialLSTMPredictor

        return SocialLSTMPredictor
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
