"""Social-LSTM baseline (Alahi et al., "Social LSTM: Human Trajectory Prediction in Crowded
Spaces", CVPR 2016): model, training, the harness predictor and a standalone array API.

Model. Every agent has an LSTM (shared weights). At step t agent i gets
  e_i = ReLU(W_e v_i^t)                       v = displacement / dt_s (m/s) of the last step
  H_i = sum_j 1[mn](x_j - x_i) h_j^{t-1}      social tensor: an N_o x N_o grid (`grid_size`)
                                              `neighborhood_m` wide, centred on agent i, world
                                              axes; h_j of every other agent valid at t
  a_i = ReLU(W_a vec(H_i))
  h_i^t = LSTM(h_i^{t-1}, [e_i; a_i])
and emits a bivariate Gaussian (mu_x, mu_y, sigma_x, sigma_y, rho) over its next velocity (m/s),
trained by negative log-likelihood. At inference the model observes obs_len frames and then feeds
the mean back (deterministic rollout) for all agents of the window jointly.

Training mode. By default the loss is taken over the predicted steps of exactly that rollout
(observe with true inputs, then feed the mean back): the 10 Hz tracked history is noisy, and a
model trained only with true inputs (the paper's teacher forcing, `teacher_forcing=True`) learns
to persist the last noisy step (docs/social_lstm.md gives the numbers).

Windows. Training and inference both work on target-centred windows: the target (column 0) plus
up to `max_neighbors` nearest agents valid at the last observed step and within
`neighbor_radius_m` of the target there (every actor type counts as a neighbour). A window spans
obs_len + pred_len frames (obs_len includes the current one); the loss is on the target only.

Standalone use on ETH/UCY-style arrays (rows: frame, agent_id, x, y), see docs/social_lstm.md:
    model = fit(train_rows, ETH_UCY, epochs=50, seed=0)
    preds = predict(model, observed_rows)   # {agent_id: (pred_len, 2)}
Harness: `make_predictor("social_lstm=RUN_DIR")`; training CLI:
    python -m predictor.baselines.social_lstm --data DIR --split-seeds 0 1 --out RUN_DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from predictor.baselines.cv import current_columns
from predictor.registry import PredictorSpecError, require_path
from sim.types import DT_S, HISTORY, HORIZON, VRU_TYPES, ActorType, PredictionContext

__all__ = ["SocialLSTMConfig", "HARNESS", "ETH_UCY", "Windows", "SocialLSTM", "bivariate_nll",
           "windows_from_arrays", "windows_from_shards", "train_windows", "evaluate_windows",
           "fit", "predict", "save_checkpoint", "load_checkpoint", "SocialLSTMPredictor",
           "predictor_from_spec", "main"]

CHECKPOINT_FORMAT = "social_lstm/1"


# ----------------------------------------------------------------------------- config

@dataclasses.dataclass(frozen=True)
class SocialLSTMConfig:
    """Model and window settings.

    dt_s: seconds between consecutive frames; obs_len: observed frames incl. the current one;
    pred_len: predicted frames; grid_size: N_o (pooling grid is N_o x N_o); neighborhood_m: side
    of the pooling square in metres; hidden / embed: LSTM state and embedding sizes;
    max_neighbors / neighbor_radius_m: window selection (see module doc).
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
        if self.dt_s <= 0 or self.obs_len < 2 or self.pred_len < 1:
            raise ValueError(f"SocialLSTMConfig: need dt_s > 0, obs_len >= 2, pred_len >= 1 "
                             f"(got {self.dt_s}, {self.obs_len}, {self.pred_len})")
        if self.grid_size < 1 or self.neighborhood_m <= 0 or self.hidden < 1 or self.embed < 1:
            raise ValueError("SocialLSTMConfig: grid_size, neighborhood_m, hidden and embed "
                             "must be > 0")
        if self.max_neighbors < 0 or self.neighbor_radius_m < 0:
            raise ValueError("SocialLSTMConfig: max_neighbors and neighbor_radius_m must be >= 0")

    @property
    def seq_len(self) -> int:
        return self.obs_len + self.pred_len

    @property
    def window_agents(self) -> int:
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


# ----------------------------------------------------------------------------- windows

@dataclasses.dataclass(frozen=True)
class Windows:
    """B windows of T frames and N agent columns; column 0 is the target.

    xy_m: (B, T, N, 2) float32 world-frame positions; valid: (B, T, N) bool (padding is False).
    """

    xy_m: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return int(self.xy_m.shape[0])

    def take(self, idx) -> "Windows":
        return Windows(self.xy_m[idx], self.valid[idx])

    @classmethod
    def concat(cls, parts: list["Windows"], config: SocialLSTMConfig, frames: int) -> "Windows":
        """Concatenate; an empty list gives zero windows of the config's shape."""
        if not parts:
            n = config.window_agents
            return cls(np.zeros((0, frames, n, 2), np.float32), np.zeros((0, frames, n), bool))
        return cls(np.concatenate([p.xy_m for p in parts]),
                   np.concatenate([p.valid for p in parts]))


def crop_windows(xy_m: np.ndarray, valid: np.ndarray, targets: np.ndarray, ref: int,
                 config: SocialLSTMConfig) -> Windows:
    """Target-centred windows from one scene.

    xy_m: (T, M, 2), valid: (T, M) over all M agents; targets: (K,) columns valid at frame `ref`
    (the last observed frame). Neighbours: agents valid at `ref` within neighbor_radius_m of the
    target there, nearest first, at most max_neighbors; remaining columns are padding.
    """
    t, n = xy_m.shape[0], config.window_agents
    out_xy = np.zeros((len(targets), t, n, 2), np.float32)
    out_valid = np.zeros((len(targets), t, n), bool)
    here = np.flatnonzero(valid[ref])
    for k, target in enumerate(targets):
        dist = np.linalg.norm(xy_m[ref, here] - xy_m[ref, target], axis=-1)
        order = np.argsort(dist, kind="stable")
        near = here[order][(dist[order] <= config.neighbor_radius_m) & (here[order] != target)]
        cols = np.concatenate([[target], near[:config.max_neighbors]]).astype(np.int64)
        out_xy[k, :, :len(cols)] = xy_m[:, cols]
        out_valid[k, :, :len(cols)] = valid[:, cols]
    return Windows(out_xy, out_valid)


def scene_from_rows(rows) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows (R, 4) of (frame, agent_id, x, y) -> frames (F,), ids (M,), xy (F, M, 2), valid (F, M).

    Frames are put on a regular grid (step = smallest frame difference); a missing frame is an
    all-invalid row. Raises ValueError on a bad shape, off-grid frames or duplicate rows.
    """
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != 4 or rows.shape[0] == 0:
        raise ValueError(f"trajectories must be a non-empty (R, 4) array of frame, agent_id, x, y; "
                         f"got shape {rows.shape}")
    frame = rows[:, 0].astype(np.float64)
    uniq = np.unique(frame)
    step = float(np.min(np.diff(uniq))) if len(uniq) > 1 else 1.0
    pos = (frame - uniq[0]) / step
    fi = np.rint(pos).astype(np.int64)
    if np.any(np.abs(pos - fi) > 1e-6):
        raise ValueError(f"trajectories: frames are not on a regular grid of step {step:g}")
    ids, ai = np.unique(_ids(rows[:, 1]), return_inverse=True)
    n_frames = int(fi.max()) + 1
    xy = np.zeros((n_frames, len(ids), 2), np.float64)
    valid = np.zeros((n_frames, len(ids)), bool)
    if len(np.unique(fi * len(ids) + ai)) != len(rows):
        raise ValueError("trajectories: an agent appears twice in one frame")
    xy[fi, ai] = rows[:, 2:4].astype(np.float64)
    valid[fi, ai] = True
    return uniq[0] + step * np.arange(n_frames), ids, xy, valid


def _ids(column: np.ndarray) -> np.ndarray:
    """Agent ids as ints when the column is numeric and integral, else as str."""
    try:
        f = column.astype(np.float64)
    except (TypeError, ValueError):
        return column.astype(str)
    return f.astype(np.int64) if np.all(f == np.rint(f)) else column.astype(str)


def windows_from_arrays(rows, config: SocialLSTMConfig, *, stride: int = 1) -> Windows:
    """Training windows from (frame, agent_id, x, y) rows: every window start on a `stride` grid,
    every agent present in all seq_len frames of it as a target.

    Raises ValueError as scene_from_rows.
    """
    _, _, xy, valid = scene_from_rows(rows)
    t = config.seq_len
    parts = []
    for start in range(0, xy.shape[0] - t + 1, max(int(stride), 1)):
        v = valid[start:start + t]
        targets = np.flatnonzero(v.all(axis=0))
        if len(targets):
            parts.append(crop_windows(xy[start:start + t], v, targets, config.obs_len - 1, config))
    return Windows.concat(parts, config, t)


def _context_scene(context: PredictionContext, obs_len: int) -> tuple[np.ndarray, np.ndarray]:
    """The last obs_len ticks of a context's tracks: xy (obs_len, M, 2), valid (obs_len, M),
    padded with invalid ticks at the front when the tracks are shorter."""
    tr = context.tracks
    xy, valid = tr.xy_m[-obs_len:], tr.valid[-obs_len:]
    pad = obs_len - xy.shape[0]
    if pad > 0:
        xy = np.concatenate([np.zeros((pad,) + xy.shape[1:]), xy])
        valid = np.concatenate([np.zeros((pad, valid.shape[1]), bool), valid])
    return xy, valid


def windows_from_shards(shard_dirs, config: SocialLSTMConfig, *, actor_types=VRU_TYPES,
                        stride: int = 5, max_windows: int | None = None, seed: int | None = None,
                        progress: bool = True) -> Windows:
    """Windows from dataset shards: tracked history (the predictors' input) + ground-truth future,
    one per `Shard.samples(actor_types, stride)` entry; neighbours are all actors tracked now.
    A random subset of `max_windows` is kept if given. Raises ValueError if pred_len > HORIZON."""
    from sim.dataset import Shard

    if config.pred_len > HORIZON:
        raise ValueError(f"pred_len {config.pred_len} exceeds the dataset horizon {HORIZON}")
    parts = []
    for path in tqdm(list(shard_dirs), desc="shards", disable=not progress):
        shard = Shard.open(path)
        samples = shard.samples(actor_types=tuple(actor_types), stride=stride,
                                history=config.obs_len - 1, horizon=config.pred_len)
        frames, first = np.unique(samples["frame"], return_index=True)  # samples sorted by frame
        for frame, ids in zip(frames, np.split(samples["actor_id"], first[1:])):
            ctx = shard.context(int(frame), history=config.obs_len - 1)
            xy_obs, v_obs = _context_scene(ctx, config.obs_len)
            fut_xy, fut_v = shard.future(int(frame), ctx.tracks.actor_ids, config.pred_len)
            xy = np.concatenate([xy_obs, fut_xy.transpose(1, 0, 2)])  # (T, M, 2)
            valid = np.concatenate([v_obs, fut_v.T])  # (T, M)
            targets = ctx.tracks.index_of(ids)
            parts.append(crop_windows(xy, valid, targets, config.obs_len - 1, config))
    windows = Windows.concat(parts, config, config.seq_len)
    if max_windows is not None and len(windows) > max_windows:
        keep = np.sort(np.random.default_rng(seed).choice(len(windows), max_windows, replace=False))
        windows = windows.take(keep)
    return windows


# ----------------------------------------------------------------------------- model

class SocialLSTM(nn.Module):
    """Social-LSTM over windows (B, T, N) of agents; see the module doc for the equations."""

    def __init__(self, config: SocialLSTMConfig):
        super().__init__()
        self.config = config
        g2 = config.grid_size ** 2
        self.embed_input = nn.Linear(2, config.embed)
        self.embed_social = nn.Linear(g2 * config.hidden, config.embed)
        self.cell = nn.LSTMCell(2 * config.embed, config.hidden)
        self.head = nn.Linear(config.hidden, 5)

    def social_tensor(self, xy: torch.Tensor, valid: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """(B, N, G*G*hidden) pooled hidden states of each agent's neighbours.

        xy (B, N, 2) metres, valid (B, N), h (B, N, hidden). Cell (row, col) = floor of
        ((y_j - y_i, x_j - x_i) + L/2) / (L/G); neighbours outside the square are ignored.
        """
        b, n, _ = xy.shape
        g, side = self.config.grid_size, self.config.neighborhood_m
        rel = xy[:, None, :, :] - xy[:, :, None, :]  # (B, i, j, 2): x_j - x_i
        cell = torch.floor((rel + side / 2) / (side / g)).long()  # (B, N, N, 2)
        inside = ((cell >= 0) & (cell < g)).all(dim=-1)
        not_self = ~torch.eye(n, dtype=torch.bool, device=xy.device)
        pair = inside & valid[:, :, None] & valid[:, None, :] & not_self  # (B, N, N)
        idx = (cell[..., 1] * g + cell[..., 0]).clamp(0, g * g - 1)
        onehot = nn.functional.one_hot(idx, g * g).to(h.dtype) * pair[..., None]  # (B, N, N, G²)
        return torch.einsum("bijc,bjd->bicd", onehot, h).reshape(b, n, -1)

    def step(self, vel, xy, valid, h, c):
        """One LSTM step for agents valid now (others keep their state).

        vel, xy (B, N, 2); valid (B, N); h, c (B, N, hidden) -> raw (B, N, 5), h, c.
        """
        b, n, _ = xy.shape
        e = torch.relu(self.embed_input(vel))  # (B, N, E)
        a = torch.relu(self.embed_social(self.social_tensor(xy, valid, h)))  # (B, N, E)
        h2, c2 = self.cell(torch.cat([e, a], dim=-1).reshape(b * n, -1),
                           (h.reshape(b * n, -1), c.reshape(b * n, -1)))
        keep = valid[..., None]
        h = torch.where(keep, h2.reshape(b, n, -1), h)
        c = torch.where(keep, c2.reshape(b, n, -1), c)
        return self.head(h), h, c

    def velocities(self, xy: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, T, N, 2) m/s of the step ending at each frame; 0 at frame 0 and across gaps."""
        vel = torch.zeros_like(xy)
        both = (valid[:, 1:] & valid[:, :-1])[..., None]
        vel[:, 1:] = torch.where(both, (xy[:, 1:] - xy[:, :-1]) / self.config.dt_s, 0.0)
        return vel

    def _zeros(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = xy.new_zeros(xy.shape[0], xy.shape[-2], self.config.hidden)
        return z, z.clone()

    def teacher_forced(self, xy: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """The paper's training pass, true inputs at every frame: xy (B, T, N, 2), valid (B, T, N)
        -> raw (B, T-1, N, 5), raw[:, t] the Gaussian over the velocity of the step t -> t+1."""
        vel = self.velocities(xy, valid)
        h, c = self._zeros(xy)
        out = []
        for t in range(xy.shape[1] - 1):
            raw, h, c = self.step(vel[:, t], xy[:, t], valid[:, t], h, c)
            out.append(raw)
        return torch.stack(out, dim=1)

    def forward(self, xy: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Observe xy (B, obs_len, N, 2) / valid (B, obs_len, N) with the true inputs, then feed
        the mean back for pred_len steps, moving every agent valid at the last observed frame.

        Returns raw (B, pred_len, N, 5), raw[:, k] the Gaussian over the velocity into predicted
        frame k, and positions (B, pred_len, N, 2).
        """
        vel = self.velocities(xy, valid)
        h, c = self._zeros(xy)
        for t in range(xy.shape[1]):
            raw, h, c = self.step(vel[:, t], xy[:, t], valid[:, t], h, c)
        alive, pos, raws, preds = valid[:, -1], xy[:, -1], [], []
        for k in range(self.config.pred_len):
            raws.append(raw)
            mu = raw[..., :2]
            pos = pos + mu * self.config.dt_s
            preds.append(pos)
            if k + 1 < self.config.pred_len:
                raw, h, c = self.step(mu, pos, alive, h, c)
        return torch.stack(raws, dim=1), torch.stack(preds, dim=1)

    @torch.no_grad()
    def rollout(self, xy: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Deterministic prediction: (B, pred_len, N, 2) positions, as `forward`."""
        return self(xy, valid)[1]


def bivariate_nll(raw: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-element NLL (nats) of target (..., 2) under raw (..., 5) = (mu_x, mu_y, log sigma_x,
    log sigma_y, atanh-ish rho); sigmas are clamped to [1e-3, 1e3], |rho| < 0.99."""
    mu, log_s = raw[..., :2], raw[..., 2:4].clamp(-6.9, 6.9)
    rho = 0.99 * torch.tanh(raw[..., 4])
    z = (target - mu) / torch.exp(log_s)
    one_m_r2 = 1.0 - rho ** 2
    q = (z[..., 0] ** 2 + z[..., 1] ** 2 - 2.0 * rho * z[..., 0] * z[..., 1]) / one_m_r2
    return np.log(2.0 * np.pi) + log_s.sum(-1) + 0.5 * torch.log(one_m_r2) + 0.5 * q


# ----------------------------------------------------------------------------- training

def _batch_loss(model: SocialLSTM, xy: torch.Tensor, valid: torch.Tensor, teacher_forcing: bool):
    """(mean NLL, mean squared velocity error in (m/s)^2) of the target (column 0).

    Free running (default): observe obs_len frames, feed the mean back, score the pred_len
    predicted steps, exactly as at inference. Teacher forcing (the paper): true inputs throughout,
    score every step after the first whose truth is known.
    """
    obs = model.config.obs_len
    vel = model.velocities(xy, valid)[:, :, 0]  # (B, T, 2) truth into each frame
    both = valid[:, 1:, 0] & valid[:, :-1, 0]  # (B, T-1) truth known for the step into t+1
    if teacher_forcing:
        raw0 = model.teacher_forced(xy, valid)[:, :, 0]  # (B, T-1, 5)
        target, mask = vel[:, 1:], both.clone()
        mask[:, 0] = False  # the first output has seen no velocity yet
    else:
        raw0 = model(xy[:, :obs], valid[:, :obs])[0][:, :, 0]  # (B, P, 5)
        p = raw0.shape[1]
        target, mask = vel[:, obs:obs + p], both[:, obs - 1:obs - 1 + p]
    denom = mask.sum().clamp(min=1)
    nll = (bivariate_nll(raw0, target) * mask).sum() / denom
    mse = (((raw0[..., :2] - target) ** 2).sum(-1) * mask).sum() / denom
    return nll, mse


def _tensors(windows: Windows) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(windows.xy_m.astype(np.float32)), torch.from_numpy(windows.valid)


def train_windows(model: SocialLSTM, windows: Windows, *, epochs: int, seed: int | None,
                  batch_size: int = 64, lr: float = 3e-3, grad_clip: float = 1.0,
                  teacher_forcing: bool = False, progress: bool = True,
                  on_epoch=None) -> list[dict]:
    """Adam on the target NLL (see `_batch_loss` for the two modes); returns per-epoch logs
    {epoch, nll, vel_mse, seconds}.

    `on_epoch(log)` is called after each epoch (e.g. to add validation and write a log).
    Raises ValueError for no windows or epochs < 1.
    """
    if len(windows) == 0 or epochs < 1:
        raise ValueError(f"train_windows: need windows and epochs >= 1 "
                         f"(got {len(windows)}, {epochs})")
    rng = np.random.default_rng(seed)
    xy, valid = _tensors(windows)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    history = []
    for epoch in range(epochs):
        model.train()
        start, sums, batches = time.perf_counter(), np.zeros(2), 0
        order = rng.permutation(len(windows))
        bar = tqdm(range(0, len(order), batch_size), desc=f"epoch {epoch + 1}/{epochs}",
                   disable=not progress, leave=False)
        for b0 in bar:
            idx = torch.from_numpy(order[b0:b0 + batch_size])
            nll, mse = _batch_loss(model, xy[idx], valid[idx], teacher_forcing)
            opt.zero_grad()
            nll.backward()
            nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
            opt.step()
            sums += (nll.item(), mse.item())
            batches += 1
            bar.set_postfix(nll=f"{nll.item():.3f}")
        log = {"epoch": epoch + 1, "nll": float(sums[0] / batches),
               "vel_mse": float(sums[1] / batches),
               "seconds": time.perf_counter() - start}
        if on_epoch is not None:
            on_epoch(log)
        history.append(log)
    return history


@torch.no_grad()
def rollout_windows(model: SocialLSTM, windows: Windows, *, batch_size: int = 256) -> np.ndarray:
    """(B, pred_len, 2) float64 predicted target positions from the windows' observed frames."""
    model.eval()
    obs = model.config.obs_len
    out = []
    for b0 in range(0, len(windows), batch_size):
        xy, valid = _tensors(windows.take(slice(b0, b0 + batch_size)))
        out.append(model.rollout(xy[:, :obs], valid[:, :obs])[:, :, 0].double().numpy())
    return np.concatenate(out) if out else np.zeros((0, model.config.pred_len, 2))


def evaluate_windows(model: SocialLSTM, windows: Windows) -> dict:
    """{ade_m, fde_m, count} of the target over windows whose future is fully valid."""
    obs = model.config.obs_len
    pred = rollout_windows(model, windows)
    gt, v = windows.xy_m[:, obs:, 0].astype(np.float64), windows.valid[:, obs:, 0]
    full = v.all(axis=1)
    err = np.linalg.norm(pred - gt, axis=-1)[full]  # (B', P)
    if len(err) == 0:
        return {"ade_m": float("nan"), "fde_m": float("nan"), "count": 0}
    return {"ade_m": float(err.mean()), "fde_m": float(err[:, -1].mean()), "count": int(len(err))}


def new_model(config: SocialLSTMConfig, *, seed: int | None) -> SocialLSTM:
    """A freshly initialised model; the init is seeded without touching torch's global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.default_rng(seed).integers(2 ** 31)))
        return SocialLSTM(config)


def fit(trajectories, config: SocialLSTMConfig = ETH_UCY, *, epochs: int, seed: int | None,
        stride: int = 1, batch_size: int = 64, lr: float = 3e-3, teacher_forcing: bool = False,
        progress: bool = True, history: list | None = None) -> SocialLSTM:
    """Train a Social-LSTM on (R, 4) rows (frame, agent_id, x, y) in metres.

    Windows as `windows_from_arrays(trajectories, config, stride=stride)`; per-epoch logs are
    appended to `history` if given. Raises ValueError on bad rows or when no agent spans a window.
    """
    windows = windows_from_arrays(trajectories, config, stride=stride)
    if len(windows) == 0:
        raise ValueError(f"trajectories: no agent is present for {config.seq_len} "
                         f"consecutive frames")
    model = new_model(config, seed=seed)
    logs = train_windows(model, windows, epochs=epochs, seed=seed, batch_size=batch_size, lr=lr,
                         teacher_forcing=teacher_forcing, progress=progress)
    if history is not None:
        history.extend(logs)
    return model.eval()


def predict(model: SocialLSTM, trajectories_observed) -> dict:
    """{agent_id: (pred_len, 2) float64} for every agent present at the last observed frame.

    Uses the last obs_len frames of the (R, 4) rows (frame, agent_id, x, y); earlier missing
    frames of an agent are masked. Raises ValueError as scene_from_rows.
    """
    cfg = model.config
    _, ids, xy, valid = scene_from_rows(trajectories_observed)
    xy, valid = xy[-cfg.obs_len:], valid[-cfg.obs_len:]
    if xy.shape[0] < cfg.obs_len:
        pad = cfg.obs_len - xy.shape[0]
        xy = np.concatenate([np.zeros((pad,) + xy.shape[1:]), xy])
        valid = np.concatenate([np.zeros((pad, valid.shape[1]), bool), valid])
    targets = np.flatnonzero(valid[-1])
    pred = rollout_windows(model, crop_windows(xy, valid, targets, cfg.obs_len - 1, cfg))
    return {ids[t].item(): pred[k] for k, t in enumerate(targets)}


# ----------------------------------------------------------------------------- checkpoints

def save_checkpoint(model: SocialLSTM, path: str | Path, *, extra: dict | None = None) -> Path:
    """Write {format, config, state_dict, extra} with torch.save; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(model.config),
                "state_dict": model.state_dict(), "extra": extra or {}}, path)
    return path


def load_checkpoint(path: str | Path) -> SocialLSTM:
    """Load a checkpoint file, or RUN_DIR/model.pt (weights_only=True).

    Raises FileNotFoundError if absent, ValueError if it is not a Social-LSTM checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "model.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no Social-LSTM checkpoint")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    model = SocialLSTM(SocialLSTMConfig.from_dict(ckpt["config"]))
    model.load_state_dict(ckpt["state_dict"])
    return model.eval()


# ----------------------------------------------------------------------------- harness predictor

class SocialLSTMPredictor:
    """Harness predictor: target-centred windows from `context.tracks` (world xy history of all
    tracked actors), deterministic rollout. `last_latency_s` times each `predict`."""

    name = "social_lstm"

    def __init__(self, model: SocialLSTM):
        cfg = model.config
        if abs(cfg.dt_s - DT_S) > 1e-9 or cfg.pred_len != HORIZON:
            raise ValueError(f"Social-LSTM config (dt_s={cfg.dt_s}, pred_len={cfg.pred_len}) "
                             f"does not match the harness (dt_s={DT_S}, pred_len={HORIZON})")
        self.model = model.eval()
        self.last_latency_s = float("nan")

    @classmethod
    def from_run_dir(cls, path: str | Path) -> "SocialLSTMPredictor":
        """Load RUN_DIR/model.pt (or a checkpoint file); raises as `load_checkpoint`."""
        return cls(load_checkpoint(path))

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, 60, 2) float64 world-frame centroids; raises as `current_columns`."""
        start = time.perf_counter()
        cfg = self.model.config
        cols = current_columns(context.tracks, actor_ids)
        xy, valid = _context_scene(context, cfg.obs_len)
        out = rollout_windows(self.model, crop_windows(xy, valid, cols, cfg.obs_len - 1, cfg))
        self.last_latency_s = time.perf_counter() - start
        return out


def predictor_from_spec(arg: str | None) -> SocialLSTMPredictor:
    """The registry's "social_lstm=PATH" factory (registered lazily in predictor.baselines).

    Raises PredictorSpecError for a missing PATH or one that holds no Social-LSTM checkpoint.
    """
    path = require_path("social_lstm", arg)
    try:
        return SocialLSTMPredictor.from_run_dir(path)
    except (FileNotFoundError, ValueError) as e:
        raise PredictorSpecError(f"predictor 'social_lstm': {e}") from None


# ----------------------------------------------------------------------------- CLI

def _seed_list(text: str) -> list[int]:
    try:
        return [int(s) for s in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integer seeds, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m predictor.baselines.social_lstm",
        description="Train the Social-LSTM baseline on dataset shards (tracked 1 s history + "
                    "ground-truth 6 s future of pedestrians and bicyclists; all actors are "
                    "neighbours). Writes RUN_DIR/model.pt, config.json and metrics.jsonl.")
    p.add_argument("--data", required=True, type=Path,
                   help="dataset folder of shards (made by sim.generate)")
    p.add_argument("--split-seeds", required=True, nargs="+", type=_seed_list,
                   help="scenario seeds of the training shards (meta.json 'seed'), e.g. 0 1 2")
    p.add_argument("--val-seeds", nargs="+", type=_seed_list, default=[],
                   help="seeds of validation shards: ADE/FDE logged after every epoch")
    p.add_argument("--out", required=True, type=Path, help="run folder to create")
    p.add_argument("--epochs", type=int, default=10, help="training epochs (default 10)")
    p.add_argument("--batch-size", type=int, default=64, help="windows per batch (default 64)")
    p.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate (default 3e-3)")
    p.add_argument("--stride", type=int, default=5, help="sample every STRIDE-th frame (default 5)")
    p.add_argument("--max-windows", type=int, default=20000,
                   help="random subset of training windows kept (default 20000)")
    p.add_argument("--types", default="pedestrian,bicycle",
                   help="target actor types, comma-separated (default pedestrian,bicycle)")
    p.add_argument("--teacher-forcing", action="store_true",
                   help="train as the paper (true inputs throughout) instead of feeding the mean "
                        "back over the predicted steps as at inference")
    p.add_argument("--seed", type=int, default=0, help="seed of init, subset and shuffling")
    p.add_argument("--test-scenarios", nargs="*", default=[],
                   help="scenarios held out whole (never trained or validated on)")
    return p


def _shards_with_seeds(data: Path, seeds: list[int], exclude_scenarios=()) -> list[Path]:
    """Shards whose meta.json seed is in `seeds`, never one of `exclude_scenarios` (held-out
    test maps). Raises ValueError when none is left."""
    from sim.dataset import shard_meta
    from sim.dataset import list_shards

    paths = [p for p in list_shards(data)
             if shard_meta(p).get("seed") in set(seeds)
             and shard_meta(p).get("scenario") not in set(exclude_scenarios)]
    if not paths:
        raise ValueError(f"{data}: no shard has a meta.json seed in {sorted(set(seeds))} "
                         f"outside the held-out scenarios {sorted(exclude_scenarios)}")
    return paths


def _run(args: argparse.Namespace) -> dict:
    config, flat = HARNESS, lambda xs: sorted({s for group in xs for s in group})
    types = tuple(ActorType.from_label(t.strip()) for t in args.types.split(",") if t.strip())
    if args.epochs < 1 or args.batch_size < 1 or args.stride < 1:
        raise ValueError("--epochs, --batch-size and --stride must be >= 1")
    overlap = set(flat(args.split_seeds)) & set(flat(args.val_seeds))
    if overlap:
        raise ValueError(f"--split-seeds and --val-seeds overlap: {sorted(overlap)}")
    held_out = tuple(args.test_scenarios)
    train = windows_from_shards(_shards_with_seeds(args.data, flat(args.split_seeds), held_out),
                                config,
                                actor_types=types, stride=args.stride,
                                max_windows=args.max_windows, seed=args.seed)
    if len(train) == 0:
        raise ValueError(f"{args.data}: the training shards hold no samples of types {args.types}")
    val = (windows_from_shards(_shards_with_seeds(args.data, flat(args.val_seeds), held_out),
                               config,
                               actor_types=types, stride=args.stride) if args.val_seeds else None)
    args.out.mkdir(parents=True, exist_ok=True)
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    summary = {"model": dataclasses.asdict(config), "train": settings, "train_windows": len(train)}
    (args.out / "config.json").write_text(json.dumps(summary, indent=2))
    model = new_model(config, seed=args.seed)
    log_path = args.out / "metrics.jsonl"
    log_path.write_text("")

    def on_epoch(log: dict) -> None:
        if val is not None and len(val):
            log.update({f"val_{k}": v for k, v in evaluate_windows(model, val).items()})
        with log_path.open("a") as f:
            f.write(json.dumps(log) + "\n")
        tqdm.write(json.dumps(log))

    history = train_windows(model, train, epochs=args.epochs, seed=args.seed,
                            batch_size=args.batch_size, lr=args.lr,
                            teacher_forcing=args.teacher_forcing, on_epoch=on_epoch)
    save_checkpoint(model, args.out / "model.pt", extra={"train": settings})
    return history[-1]


def main(argv=None) -> int:
    """CLI entry; bad input prints one line to stderr and returns 2."""
    args = _parser().parse_args(argv)
    from sim.dataset import ShardError

    try:
        last = _run(args)
    except (ValueError, ShardError, OSError) as e:
        print(f"social_lstm: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'model.pt'} (last epoch: {json.dumps(last)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
