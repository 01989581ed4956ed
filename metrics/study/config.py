"""The `python -m metrics.study` study's scale and plan: `StudyConfig` (seeds, data, schedule,
validation, parallel children), the presets (`PRESETS`: cpu, tiny, paper; metrics/study/run.py's
docstring says what each one trains), and the training runs of a study (`StudyRun`,
`study_runs`: Table I's vehicle architectures, Table II's RasterNet ablations, MTP and
fine-tuned rows per actor type and training seed).
"""

from __future__ import annotations

import dataclasses

from metrics.study.modal import MTP_MODES

# predictor.baselines.social_lstm.config.LR_SCHEDULES, spelled here so that importing the study's
# presets does not load torch (tests/test_study.py checks the two agree)
SOCIAL_LSTM_SCHEDULES = ("constant", "cosine", "plateau", "thirds")

__all__ = ["ABLATIONS", "ARCHS", "PRESETS", "StudyConfig", "StudyRun", "seed_suffix",
           "study_runs"]


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Scale of the study. Seeds split the shards: train / val / test; `heldout_scenarios` get
    only the test seed, so their maps are never seen in training: `campus` (a generated random
    street net) and `bad_hersfeld` (a real town centre imported from OpenStreetMap, not made by
    netgenerate; scenarios/nets/README.md)."""

    scenarios: tuple[str, ...] = ("urban_grid", "midblock", "spider")
    heldout_scenarios: tuple[str, ...] = ("campus", "bad_hersfeld")
    train_seeds: tuple[int, ...] = (0, 1)
    val_seeds: tuple[int, ...] = (2,)
    test_seeds: tuple[int, ...] = (3,)
    duration_s: float = 300.0
    raster_size: int | None = 64
    raster_min_box_px: float = 0.0  # actor boxes drawn at least this many px (RasterConfig)
    raster_min_tl_px: float = 0.0  # traffic-light markers drawn at least this many px across
    iterations: int = 200
    vehicle_iterations: int = 250
    batch: int = 32
    lr: float = 1e-3
    lr_decay: float = 0.9  # StepLR factor
    lr_decay_every: int = 20_000
    lr_decays_per_run: int | None = None  # K: decay every iterations // K (overrides _every)
    stride: int = 5
    max_samples: int | None = 20_000
    val_every: int = 125
    val_max_samples: int = 256
    vehicle_val_every: int | None = None  # None: val_every
    vehicle_val_max_samples: int | None = None  # None: val_max_samples
    eval_stride: int = 30  # every 3 s: all VRUs of a frame share one predictor call
    eval_max_samples: int | None = None
    social_lstm_epochs: int = 30  # at most: stops after `social_lstm_patience` epochs without
    social_lstm_patience: int = 3  # a better validation ADE, and keeps the best epoch
    social_lstm_windows: int | None = None  # None: every training window
    social_lstm_lr_schedule: str = "plateau"  # its --lr-schedule (predictor.baselines.social_lstm)
    workers: int = 1
    parallel: int = 1  # training children at a time (each one OpenMP thread)
    social_lstm_val_windows: int | None = None  # validation windows (None: all)
    seed: int = 0
    model_seeds: tuple[int, ...] = (0,)  # training seeds of every VRU RasterNet row
    highway_env: str | None = "intersection-v1"  # second vehicle source for pre-training

    def __post_init__(self):
        overlap = set(self.train_seeds) & (set(self.val_seeds) | set(self.test_seeds))
        if overlap or set(self.val_seeds) & set(self.test_seeds):
            raise ValueError(f"study seeds overlap between splits: {sorted(overlap)}")
        if self.iterations < 1 or self.batch < 1 or self.parallel < 1:
            raise ValueError("iterations, batch and parallel must be >= 1")
        for name in ("vehicle_val_every", "vehicle_val_max_samples", "social_lstm_val_windows",
                     "lr_decays_per_run"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name} must be >= 1 (or None), got {v}")
        if self.lr_decays_per_run is not None and self.lr_decays_per_run > min(
                self.iterations, self.vehicle_iterations):
            raise ValueError(f"lr_decays_per_run {self.lr_decays_per_run} decays do not fit "
                             f"{min(self.iterations, self.vehicle_iterations)} iterations")
        if self.social_lstm_lr_schedule not in SOCIAL_LSTM_SCHEDULES:
            raise ValueError(f"social_lstm_lr_schedule {self.social_lstm_lr_schedule!r} is not one "
                             f"of {', '.join(SOCIAL_LSTM_SCHEDULES)}")
        if not self.model_seeds or len(set(self.model_seeds)) != len(self.model_seeds):
            raise ValueError(f"model_seeds must be distinct and non-empty: {self.model_seeds}")
        from sim.common.seeds import MAX_SEED

        for name in ("train_seeds", "val_seeds", "test_seeds", "model_seeds"):
            bad = [s for s in getattr(self, name) if not 0 <= s <= MAX_SEED]
            if bad:
                raise ValueError(f"{name}: seeds must be in 0..{MAX_SEED}, got {bad[0]}")


PRESETS = {
    # Trained to a plateau (issue 23; docs/results/benchmarks.md "The cpu study's budget"): the
    # shipped models' schedule (lr 1e-3, x0.3 every third of the run: at 2,666 and 5,332, so the
    # last real decay comes before the last quarter, and a third at 7,998 that acts on two
    # iterations) on every training sample, validated 20 times a run on 4,096 samples; two
    # one-thread training children at a time. Cut to fit ~6 h of 2 cores: 8,000 iterations (the
    # shipped 12,000-iteration runs gained 0.69 % (pedestrian) and 2.94 % (bicycle) after 8,000:
    # a row may end just short of the 2 % rule, which its page line says), two training seeds
    # (three before), the vehicle rows (Table I) at 1,000 iterations.
    # Social-LSTM: 30 epochs over a 10k-window subset, 8k validation windows, lr x0.3 after each
    # third of the epochs (the shipped recipe's halving on a stalled epoch did not plateau: +2.70 %
    # in the last quarter, models/README.md).
    "cpu": StudyConfig(model_seeds=(0, 1), iterations=8000, vehicle_iterations=1000,
                       lr_decay=0.3, lr_decays_per_run=3, max_samples=None,
                       val_every=400, val_max_samples=4096, vehicle_val_every=50,
                       vehicle_val_max_samples=1024, raster_min_box_px=2.0,
                       raster_min_tl_px=4.0, workers=0, parallel=2, social_lstm_epochs=30,
                       social_lstm_patience=30, social_lstm_windows=10_000,
                       social_lstm_val_windows=8000, social_lstm_lr_schedule="thirds"),
    "tiny": StudyConfig(scenarios=("urban_grid",), heldout_scenarios=("midblock",), duration_s=60,
                        highway_env=None,
                        raster_size=64, iterations=20, vehicle_iterations=20, batch=8,
                        val_every=10, val_max_samples=64, eval_max_samples=100,
                        social_lstm_epochs=8, social_lstm_windows=2000, social_lstm_patience=2,
                        max_samples=2000, workers=0),
    "paper": StudyConfig(duration_s=600.0, raster_size=None, iterations=100_000,
                         vehicle_iterations=100_000, batch=64, lr=1e-4, stride=1, max_samples=None,
                         val_every=2000, val_max_samples=4096, eval_stride=1,
                         eval_max_samples=None, social_lstm_epochs=30,
                         social_lstm_windows=1_000_000, workers=8),
}


@dataclasses.dataclass(frozen=True)
class StudyRun:
    """One training run of the study."""

    name: str
    actor_type: str
    raster: str = "paper"
    arch: str = "fmnet"
    fusion: str = "spatial"
    init: str | None = None  # name of the run whose best.pt starts this one
    source: str = "sumo"  # training data: "sumo" (SUMO shards) or "highway" (highway-env shards)
    seed: int = 0  # training seed
    modes: int = 1  # trajectory modes: 1 the paper's head, > 1 an MTP head (TrainConfig.modes)


ABLATIONS = (("RasterNet 0.2 m (paper)", "paper"), ("RasterNet 0.1 m", "res_0_1"),
             ("RasterNet 0.3 m", "res_0_3"), ("no rotation", "no_rotation"),
             ("no traffic lights", "no_traffic_lights"), ("no lane heading", "no_lane_heading"),
             ("learned colours", "learned_colors"))
ARCHS = (("AlexNet", "alexnet", "concat"), ("ResNet18", "resnet18", "concat"),
         ("MobileNetV2-0.5", "mobilenet_v2_0.5", "concat"), ("MnasNet-0.5", "mnasnet_0.5", "concat"),
         ("FMNet concat", "fmnet", "concat"), ("FMNet spatial", "fmnet", "spatial"))


def study_runs(cfg: StudyConfig) -> list[StudyRun]:
    """Every training run, vehicle runs first (the fine-tuning rows depend on them)."""
    runs = [StudyRun(f"vehicle_{arch}_{fusion}", "vehicle", arch=arch, fusion=fusion)
            for _, arch, fusion in ARCHS]
    if cfg.highway_env:
        runs.append(StudyRun("vehicle_highway_fmnet_spatial", "vehicle", source="highway"))
    for s in cfg.model_seeds:
        tag = seed_suffix(cfg, s)
        for atype in ("bicycle", "pedestrian"):
            runs += [StudyRun(f"{atype}_{preset}{tag}", atype, raster=preset, seed=s)
                     for _, preset in ABLATIONS]
            runs.append(StudyRun(f"{atype}_mtp{MTP_MODES}{tag}", atype, modes=MTP_MODES, seed=s))
            runs.append(StudyRun(f"{atype}_finetuned{tag}", atype, init="vehicle_fmnet_spatial",
                                 seed=s))
            if cfg.highway_env:
                runs.append(StudyRun(f"{atype}_finetuned_highway{tag}", atype,
                                     init="vehicle_highway_fmnet_spatial", seed=s))
    return runs


def seed_suffix(cfg: StudyConfig, seed: int) -> str:
    """Run-name suffix of a training seed: "" for the first of `model_seeds`, else "_seedN"."""
    return "" if seed == cfg.model_seeds[0] else f"_seed{seed}"
