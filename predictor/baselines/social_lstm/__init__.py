"""Social-LSTM baseline (Alahi et al., CVPR 2016): the harness predictor "social_lstm=RUN_DIR" and
a standalone tool for trajectories of your own (docs/social_lstm.md).

Modules: `config` (model / window and training settings), `scenes` (scenes, text-file loaders
that refuse NaN and off-grid frames by line and column), `windows` (target-centred windows,
bucketed batches, ADE / FDE), `model` (the torch module), `train` (training with validation
selection, early stopping, lr schedules, a bar over the windows; rollout), `constant_velocity`
(the baseline to beat), `api` (`fit` / `predict` / `constant_velocity` / `evaluate` on scenes),
`checkpoint` (the project's checkpoint format), `predictor` (the harness predictor), `cli`
(training on shards, `--data DIR --train-seeds 0 1`, or on text scenes, `--scenes DIR` with
DIR/train, DIR/val, DIR/test; `python -m predictor.baselines.social_lstm ... --out RUN_DIR`).

Standalone use (one Scene, rows array (frame, agent_id, x, y in metres), text file or folder
per scene; agents of different scenes are never neighbours), one leave-one-out fold:
    result = fit("datasets/hotel/train", ETH_UCY, val="datasets/hotel/val", epochs=50,
                 patience=5, seed=0)
    scores = evaluate(result.model, "datasets/hotel/test", verbose=True)  # and constant velocity
    preds = predict(result.model, observed_scene)   # {agent_id: (pred_len, 2)}
"""

from predictor.baselines.social_lstm.api import (constant_velocity, evaluate, fit, format_scores,
                                                 predict)
from predictor.baselines.social_lstm.checkpoint import load_checkpoint, save_checkpoint
from predictor.baselines.social_lstm.cli import main
from predictor.baselines.social_lstm.config import (ETH_UCY, HARNESS, SocialLSTMConfig,
                                                    TrainConfig)
from predictor.baselines.social_lstm.constant_velocity import (cv_rollout_windows,
                                                               evaluate_cv_windows)
from predictor.baselines.social_lstm.model import SocialLSTM, bivariate_nll, new_model
from predictor.baselines.social_lstm.predictor import SocialLSTMPredictor, predictor_from_spec
from predictor.baselines.social_lstm.scenes import (Scene, as_scenes, load_scene_file,
                                                    load_scene_folder)
from predictor.baselines.social_lstm.train import (FitResult, evaluate_windows, rollout_windows,
                                                   train_windows)
from predictor.baselines.social_lstm.windows import (Windows, crop_windows, windows_from_scenes,
                                                     windows_from_shards)

__all__ = ["SocialLSTMConfig", "TrainConfig", "HARNESS", "ETH_UCY", "Scene", "as_scenes",
           "load_scene_file", "load_scene_folder", "Windows", "crop_windows",
           "windows_from_scenes", "windows_from_shards", "SocialLSTM", "bivariate_nll",
           "new_model", "FitResult", "train_windows", "rollout_windows", "evaluate_windows",
           "cv_rollout_windows", "evaluate_cv_windows", "fit", "predict", "constant_velocity",
           "evaluate", "format_scores", "save_checkpoint", "load_checkpoint",
           "SocialLSTMPredictor", "predictor_from_spec", "main"]
