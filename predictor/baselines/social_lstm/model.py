"""Social-LSTM (Alahi et al., "Social LSTM: Human Trajectory Prediction in Crowded Spaces",
CVPR 2016) as a torch module over windows (B, T, N) of agents.

Every agent has an LSTM (shared weights). At step t agent i gets
  e_i = ReLU(W_e v_i^t)                       v = displacement / dt_s (m/s) of the last step
  H_i = sum_j 1[mn](x_j - x_i) h_j^{t-1}      social tensor: an N_o x N_o grid (`grid_size`)
                                              `neighborhood_m` wide, centred on agent i, world
                                              axes; h_j of every other agent valid at t
  a_i = ReLU(W_a vec(H_i))
  h_i^t = LSTM(h_i^{t-1}, [e_i; a_i])
and emits a bivariate Gaussian (mu_x, mu_y, sigma_x, sigma_y, rho) over its next velocity (m/s),
trained by negative log-likelihood. At inference the model observes obs_len frames and then feeds
the mean back (deterministic rollout) for all agents of the window jointly. Padding columns
(valid False everywhere) change nothing for the valid agents, so a window may be cut to its
filled columns.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from predictor.baselines.social_lstm.config import SocialLSTMConfig

__all__ = ["SocialLSTM", "bivariate_nll", "new_model"]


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


def new_model(config: SocialLSTMConfig, *, seed: int | None) -> SocialLSTM:
    """A freshly initialised model; the init is seeded without touching torch's global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.default_rng(seed).integers(2 ** 31)))
        return SocialLSTM(config)
