"""The raster-CNN `Predictor` (`RasterNetPredictor`): FMNet, or any other raster model a
`predictor.train` run produced. Its spec name stays `fmnet=` (the paper's model; it serves every
raster CNN, the architecture is read from the checkpoint):

    make_predictor("fmnet=runs/ped_fmnet")           # the run's best.pt
    make_predictor("fmnet=runs/ped_fmnet/last.pt")   # a given checkpoint of the run
    make_predictor("fmnet_onnx=runs/ped_fmnet")      # its network run by onnxruntime (CPU)
    make_predictor("fmnet=models")                   # one model per actor type (below)

Per tick, all requested actors are rasterized in one `Rasterizer.render` call and predicted in one
batched forward pass (chunks of `batch_size`); actor-frame outputs go back to the world frame with
the tracked pose at the current tick. A model trained on one actor type is applied to whatever ids
are given.

Per actor type: a PATH that is a folder with no run.json of its own is a folder of runs. Every
subfolder holding a run.json is loaded (its best.pt; other subfolders, e.g. models/social_lstm,
are skipped) and keyed by its run.json's config.actor_type; `predictor.by_type.ByTypePredictor`
then sends each actor to its type's model. Two runs of one type, a folder with no run, or an
actor of a type no run was trained on each raise a one-line error naming the type and the paths.

A model with an MTP head (`--modes M`) and / or a spread head (`--spread`) is served by
`predict_modes` (M world-frame modes, softmax probabilities, spreads in metres); its `predict`
returns the most likely mode, so every unimodal caller keeps working.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from predictor.by_type import ByTypePredictor
from predictor.data import state_features
from sim.common.errors import one_line
from sim.geometry import to_world_frame
from predictor.predictors import PredictorSpecError, require_path
from sim.types import HORIZON, ActorType, MultiModal, PredictionContext

__all__ = ["RasterNetPredictor", "make_raster_net", "make_raster_net_onnx", "find_runs",
           "load_run_config"]

_MAX_CACHED_MAPS = 4


def load_run_config(run_dir_or_ckpt) -> tuple[Path, dict]:
    """(checkpoint path, run.json dict) for a run directory (-> best.pt) or a .pt inside one.

    Raises FileNotFoundError naming the missing checkpoint or run.json, ValueError naming
    run.json if it is not JSON or lacks its "config" field (and predictor.models.CheckpointError for a bad checkpoint).
    """
    path = Path(run_dir_or_ckpt)
    ckpt = path / "best.pt" if path.is_dir() else path
    run_json = ckpt.parent / "run.json"
    for f in (ckpt, run_json):
        if not f.is_file():
            raise FileNotFoundError(f"{f}: not found (expected a predictor.train run directory)")
    try:
        run = json.loads(run_json.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{run_json}: not a JSON run record ({one_line(e)})") from None
    if not isinstance(run, dict) or not isinstance(run.get("config"), dict):
        raise ValueError(f"{run_json}: field 'config' missing")
    return ckpt, run


def find_runs(folder) -> dict[str, Path]:
    """{actor-type label: run directory} of the predictor.train runs directly under `folder` (the
    subfolders holding a run.json), in name order; other subfolders are skipped.

    Raises PredictorSpecError naming the folder when it holds no run, and naming the type and both
    paths for two runs of one type; PredictorSpecError too for a run without its best.pt or a
    run.json without config.actor_type / with an unknown one (the load error as its message).
    """
    folder = Path(folder)
    runs: dict[str, Path] = {}
    for sub in sorted(p for p in folder.iterdir() if (p / "run.json").is_file()):
        try:
            _, run = load_run_config(sub)
            label = run["config"].get("actor_type")
            if not isinstance(label, str):
                raise ValueError("field 'config.actor_type' missing")
            label = ActorType.from_label(label).label
        except (OSError, ValueError, KeyError) as e:
            raise PredictorSpecError(f"{sub / 'run.json'}: {e}") from None
        if label in runs:
            raise PredictorSpecError(f"{folder}: two runs for actor type {label!r}: {runs[label]} "
                                     f"and {sub} (keep one per type)")
        runs[label] = sub
    if not runs:
        raise PredictorSpecError(f"{folder}: neither a predictor.train run (no run.json) nor a "
                                 f"folder of runs (no subfolder with a run.json)")
    return runs


def _raster_config(cfg: dict):
    from predictor.raster import training_config

    return training_config(cfg["raster"], cfg.get("raster_size"),
                           min_box_px=cfg.get("raster_min_box_px", 0.0),
                           min_tl_px=cfg.get("raster_min_tl_px", 0.0))


class RasterNetPredictor:
    """Raster-model predictor loaded from a training run.

    run_dir_or_ckpt: run directory (loads best.pt) or a checkpoint file next to its run.json.
    device: torch device string; batch_size: targets per forward pass.
    Attributes: name (the arch), actor_type (trained on), raster_config, model,
    last_latency_s (wall seconds of the last `predict`: rasterize + forward + transform),
    predict_hz (2: the closed loop's real-time target rate for a raster CNN on a CPU).
    """

    predict_hz = 2.0

    def __init__(self, run_dir_or_ckpt, *, device: str = "cpu", batch_size: int = 64):
        from predictor.models.checkpoint import load_checkpoint

        ckpt, run = load_run_config(run_dir_or_ckpt)
        cfg = run["config"]
        self.device = torch.device(device)
        self.batch_size = int(batch_size)
        self.raster_config = _raster_config(cfg)
        self.actor_type = cfg["actor_type"]
        self.model = load_checkpoint(ckpt, map_location=self.device).model.eval()
        self.name = str(self.model.arch)
        self.checkpoint_path = ckpt
        self.last_latency_s = float("nan")
        self._rasterizers: dict[int, tuple] = {}

    def _rasterizer(self, hdmap):
        """One Rasterizer per map object (keyed by identity; the map is kept alive with it)."""
        from predictor.raster import Rasterizer

        hit = self._rasterizers.get(id(hdmap))
        if hit is not None and hit[0] is hdmap:
            return hit[1]
        if len(self._rasterizers) >= _MAX_CACHED_MAPS:
            self._rasterizers.pop(next(iter(self._rasterizers)))
        r = Rasterizer(hdmap, self.raster_config)
        self._rasterizers[id(hdmap)] = (hdmap, r)
        return r

    @property
    def modes(self) -> int:
        """M, the number of modes the model predicts (1 for the paper's head)."""
        return int(self.model.modes)

    @property
    def spread_kind(self) -> str:
        """"laplace" / "gaussian" for a model with a spread head, else ""."""
        kind = str(self.model.spread)
        return "" if kind == "none" else kind

    def _chunks(self, images: np.ndarray, state: np.ndarray):
        """(raster (b, C, n, n) float in [0, 1], state (b, D)) tensors on the device, b <=
        batch_size."""
        for a in range(0, len(images), self.batch_size):
            raster = torch.from_numpy(images[a:a + self.batch_size]).to(self.device).float().div_(255.0)
            yield raster, torch.from_numpy(state[a:a + self.batch_size]).to(self.device)

    def _run(self, context: PredictionContext, actor_ids, forward, empty):
        """`forward(images, state, xy_m (K, 2), heading_rad (K,))` on the K actors' rasters (one
        `Rasterizer.render` call), `empty` for K = 0; times it into last_latency_s."""
        t0 = time.perf_counter()
        ids = list(actor_ids)
        out = empty
        if ids:
            tracks = context.tracks
            cols = tracks.index_of(ids)
            images = self._rasterizer(context.hdmap).render(tracks, context.signals, ids).images
            out = forward(images, state_features(tracks, cols), tracks.xy_m[-1, cols],
                          tracks.heading_rad[-1, cols])
        self.last_latency_s = time.perf_counter() - t0
        return out

    @torch.inference_mode()
    def _trajectories(self, images, state, xy_m, heading_rad) -> np.ndarray:
        """(K, 60, 2) world-frame trajectories (the most likely mode of a multimodal head)."""
        pred = np.concatenate([self.model(r, s).float().cpu().numpy()  # (b, 60, 2) actor frame
                               for r, s in self._chunks(images, state)]).astype(np.float64)
        return to_world_frame(pred, xy_m, heading_rad)

    @torch.inference_mode()
    def _modes(self, images, state, xy_m, heading_rad) -> MultiModal:
        """Every mode of the K actors in the world frame, probabilities and spreads."""
        xy, prob, spread = [], [], []
        for raster, st in self._chunks(images, state):
            out = self.model.forward_modes(raster, st)
            xy.append(out.xy.float().cpu().numpy())
            prob.append(torch.softmax(out.logits.double(), dim=1).cpu().numpy())
            if out.spread is not None:
                spread.append(out.spread.float().cpu().numpy())
        xy, prob = np.concatenate(xy).astype(np.float64), np.concatenate(prob)
        k, m = prob.shape
        world = to_world_frame(xy.reshape(k * m, HORIZON, 2), np.repeat(xy_m, m, axis=0),
                               np.repeat(heading_rad, m)).reshape(k, m, HORIZON, 2)
        return MultiModal(world, prob / prob.sum(axis=1, keepdims=True),
                          np.concatenate(spread).astype(np.float64) if spread else None,
                          self.spread_kind)

    def predict_modes(self, context: PredictionContext, actor_ids) -> MultiModal:
        """`sim.types.MultiModal` of the K actors: (K, M, 60, 2) world-frame modes, (K, M)
        probabilities and (K, M, 60) spreads (m) where the model has a spread head; M = 1 with
        probability 1 for the paper's head. Raises as `predict`."""
        if self.modes == 1 and not self.spread_kind:
            return MultiModal.unimodal(self.predict(context, actor_ids))
        empty = MultiModal(np.zeros((0, self.modes, HORIZON, 2)), np.zeros((0, self.modes)),
                           np.zeros((0, self.modes, HORIZON)) if self.spread_kind else None,
                           self.spread_kind)
        return self._run(context, actor_ids, self._modes, empty)

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, HORIZON, 2) float64 world-frame centroids at t+0.1 s .. t+6 s for `actor_ids`.

        Raises KeyError for an id not in context.tracks, ValueError for one not tracked now.
        """
        return self._run(context, actor_ids, self._trajectories, np.zeros((0, HORIZON, 2)))


def _is_folder_of_runs(path: Path) -> bool:
    return path.is_dir() and not (path / "run.json").is_file()


def _load(name: str, arg: str | None, *, device: str, prepare):
    """One RasterNetPredictor for a run / checkpoint PATH, a ByTypePredictor for a folder of runs;
    `prepare(predictor)` adapts each loaded model (channels-last, ONNX)."""
    path = require_path(name, arg)
    if not _is_folder_of_runs(path):
        return prepare(RasterNetPredictor(path, device=device))
    runs = find_runs(path)
    models = {label: prepare(RasterNetPredictor(run, device=device)) for label, run in runs.items()}
    for first, p in zip(models.values(), list(models.values())[1:]):
        if p.raster_config == first.raster_config:
            p._rasterizers = first._rasterizers  # one Rasterizer per map for models that share it
    try:
        return ByTypePredictor(models, sources=runs)
    except ValueError as e:
        raise PredictorSpecError(f"{name}={arg}: {e}") from None


def make_raster_net(arg: str | None):
    """`fmnet=RUN_DIR` or `fmnet=CKPT.pt`: any raster model trained by predictor.train, run by
    torch (CUDA when available); `fmnet=FOLDER` of runs: one model per actor type. On the CPU the
    weights are kept channels-last, which measured 1.6-2.2x faster for the shipped model at batch
    5-32 (benchmarks/runtimes.py)."""
    device = "cuda" if torch.cuda.is_available() else "cpu"

    def prepare(predictor: RasterNetPredictor) -> RasterNetPredictor:
        if device == "cpu":
            predictor.model = predictor.model.to(memory_format=torch.channels_last)
        return predictor

    return _load("fmnet", arg, device=device, prepare=prepare)


def make_raster_net_onnx(arg: str | None):
    """`fmnet_onnx=RUN_DIR`, `fmnet_onnx=CKPT.pt` or `fmnet_onnx=FOLDER` of runs: the same
    predictor with its network(s) exported to ONNX and run by onnxruntime on the CPU
    (`predictor.models.onnx_export.OnnxModel`, exported at the first prediction; as many threads
    as torch has). Needs `pip install .[onnx]`."""
    from predictor.models.onnx_export import OnnxModel

    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        raise PredictorSpecError("predictor 'fmnet_onnx' needs onnxruntime: pip install .[onnx]") from None

    def prepare(predictor: RasterNetPredictor) -> RasterNetPredictor:
        predictor.model = OnnxModel(predictor.model)
        return predictor

    return _load("fmnet_onnx", arg, device="cpu", prepare=prepare)
