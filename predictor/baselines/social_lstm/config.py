"""Settings of the Social-LSTM baseline: the model and its windows (`SocialLSTMConfig`, stored in
every checkpoint) and one training run (`TrainConfig`)."""

from __future__ import annotations

import dataclasses
import math

from sim.types import DT_S, HISTORY, HORIZON

__all__ = ["SocialLSTMConfig", "HARNESS", "ETH_UCY", "TrainConfig", "LR_SCHEDULES"]

LR_SCHEDULES = ("constant", "cosine", "plateau", "thirds")
THIRDS_DECAY = 0.3  # the "thirds" schedule: lr x THIRDS_DECAY after each third of the epochs


def _positive(x: float) -> bool:
    """True for a finite number > 0 (NaN and inf are not)."""
    return math.isfinite(x) and x > 0


@dataclasses.dataclass(frozen=True)
class SocialLSTMConfig:
    """Model and window settings.

    dt_s: seconds between consecutive frames; obs_len: observed frames incl. the current one;
    pred_len: predicted frames; grid_size: N_o (pooling grid is N_o x N_o); neighborhood_m: side
    of the pooling square in metres; hidden / embed: LSTM state and embedding sizes;
    max_neighbors / neighbor_radius_m: window selection (see `windows.crop_windows`).
    Raises ValueError for non-positive (or non-finite) sizes.
    """

    dt_s: float = DT_S
    obs_len: int = HISTORY + 1
    pred_len: int = HORIZON
    grid_size: int = 4
    neighborhood_m: float = 8.0
    hidden: int = 64
    embed: int = 32
    max_neighbors: int = 8
    neighbor_radius_m: float = 12.0

    def __post_init__(self):
        if not _positive(self.dt_s) or self.obs_len < 2 or self.pred_len < 1:
            raise ValueError(f"SocialLSTMConfig: need dt_s > 0, obs_len >= 2, pred_len >= 1 "
                             f"(got {self.dt_s}, {self.obs_len}, {self.pred_len})")
        if self.grid_size < 1 or not _positive(self.neighborhood_m) or self.hidden < 1 \
                or self.embed < 1:
            raise ValueError("SocialLSTMConfig: grid_size, neighborhood_m, hidden and embed "
                             "must be > 0")
        if self.max_neighbors < 0 or not (math.isfinite(self.neighbor_radius_m)
                                          and self.neighbor_radius_m >= 0):
            raise ValueError("SocialLSTMConfig: max_neighbors and neighbor_radius_m must be >= 0")

    @property
    def seq_len(self) -> int:
        """Frames of a training window: obs_len + pred_len."""
        return self.obs_len + self.pred_len

    @property
    def window_agents(self) -> int:
        """Agent columns of a padded window: the target + max_neighbors."""
        return self.max_neighbors + 1

    @classmethod
    def from_dict(cls, d: dict) -> "SocialLSTMConfig":
        """Build from a stored dict; raises ValueError naming an unknown field."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"SocialLSTMConfig: unknown field(s) {unknown}")
        return cls(**d)


# The harness: 10 Hz, 1 s observed (11 frames), 6 s predicted, pedestrians among vehicles.
HARNESS = SocialLSTMConfig()
# ETH/UCY protocol: 2.5 Hz, 8 observed, 12 predicted; sizes as in the paper (embed 64, hidden 128).
ETH_UCY = SocialLSTMConfig(dt_s=0.4, obs_len=8, pred_len=12, grid_size=4, neighborhood_m=4.0,
                           hidden=128, embed=64, max_neighbors=16, neighbor_radius_m=6.0)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run (`train.train_windows`).

    epochs: at most this many passes over the windows; batch_size: windows per Adam step;
    lr: Adam learning rate; lr_schedule: "constant", "cosine" (per epoch down to lr / 100 at the
    last epoch), "plateau" (halve when the validation ADE has not improved for 2 epochs; needs
    validation windows) or "thirds" (x0.3 after each third of the epochs, rounded up: after
    epochs 10 and 20 of 30, 3 and 6 of 7; the shipped FMNets' schedule scaled to the run, so
    that its last decay comes before the last quarter that the plateau rule judges; a 2-epoch
    run decays once, after its first); grad_clip: max gradient norm; teacher_forcing: the
    paper's training pass instead of the free-running default (see `train.batch_loss`);
    bucket: batch windows of the same agent count together and drop their padding columns, so
    that cost follows the real number of agents (False: every window padded to max_neighbors +
    1, the pre-bucketing path); patience: stop after this many epochs without a better
    validation ADE (None: never; needs validation windows); keep_best: with validation windows,
    end on the weights of the epoch with the lowest validation ADE instead of the last epoch's.
    Raises ValueError for values out of range (NaN and inf included) or an unknown schedule.
    """

    epochs: int = 10
    batch_size: int = 64
    lr: float = 3e-3
    lr_schedule: str = "constant"
    grad_clip: float = 1.0
    teacher_forcing: bool = False
    bucket: bool = True
    patience: int | None = None
    keep_best: bool = True

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1 or not _positive(self.lr) \
                or not _positive(self.grad_clip):
            raise ValueError(f"TrainConfig: need epochs >= 1, batch_size >= 1, lr > 0 and "
                             f"grad_clip > 0 (got {self.epochs}, {self.batch_size}, {self.lr}, "
                             f"{self.grad_clip})")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"TrainConfig: lr_schedule {self.lr_schedule!r} is not one of "
                             f"{', '.join(LR_SCHEDULES)}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"TrainConfig: patience must be >= 1 or None (got {self.patience})")

    @property
    def needs_validation(self) -> bool:
        """True when the settings only work with validation windows (patience, plateau)."""
        return self.patience is not None or self.lr_schedule == "plateau"
