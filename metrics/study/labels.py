"""Display labels of the study's resolution rows: what a table prints beside "RasterNet 0.1 m".

The study names its rows by the paper's raster preset (0.1 / 0.2 / 0.3 m per pixel at 300 px,
i.e. 30 / 60 / 90 m views). A preset with a smaller `raster_size` keeps each preset's field of
view, so its real resolution is view / raster_size: at 64 px, 0.47 / 0.94 / 1.41 m per pixel.
Every table of the study prints that beside the label (`display_label`, `relabel_markdown`).
"""

from __future__ import annotations

import re

__all__ = ["PAPER_RASTER_PX", "RESOLUTION_ROWS", "metres_per_px", "display_label",
           "relabel_markdown", "ukf_row_note"]

PAPER_RASTER_PX = 300  # the paper's raster side (px)
RESOLUTION_ROWS = {"RasterNet 0.1 m": 0.1, "RasterNet 0.2 m (paper)": 0.2, "RasterNet 0.3 m": 0.3}
_CELL = re.compile(r"\| (RasterNet 0\.[123] m(?: \(paper\))?)((?: \[seed \d+\])?(?: @ [\w-]+)?) "
                   r"(?=\|)")


def metres_per_px(preset_m_per_px: float, raster_size: int | None) -> float:
    """Real resolution (m/px) of a preset drawn at `raster_size` px with its field of view kept
    (None or 300: the preset's own). Raises ValueError for a size < 1."""
    if raster_size is None:
        return preset_m_per_px
    if raster_size < 1:
        raise ValueError(f"raster_size must be >= 1, got {raster_size}")
    return preset_m_per_px * PAPER_RASTER_PX / raster_size


def display_label(label: str, raster_size: int | None) -> str:
    """`label` with the real resolution appended when it names a resolution row drawn at another
    size, e.g. "RasterNet 0.1 m" at 64 px -> "RasterNet 0.1 m preset (64 px: 0.47 m/px)";
    suffixes (" [seed 1]", " @ campus") are kept. Other labels come back unchanged."""
    for name, res in RESOLUTION_ROWS.items():
        if label == name or label.startswith(name + " "):
            if raster_size is None or raster_size == PAPER_RASTER_PX:
                return label
            real = metres_per_px(res, raster_size)
            return f"{name} preset ({raster_size} px: {real:.2f} m/px){label[len(name):]}"
    return label


def relabel_markdown(text: str, raster_size: int | None) -> str:
    """Every markdown table cell of `text` that holds a resolution row's label, relabelled by
    `display_label` (idempotent: a relabelled cell no longer matches)."""
    return _CELL.sub(lambda m: f"| {display_label(m.group(1) + m.group(2), raster_size)} ", text)


def ukf_row_note(study: dict) -> str:
    """What the study JSON's UKF row is: the rollout decay it recorded (`ukf_rollout`), or, for a
    JSON written before the decay existed, the plain CTRA rollout (acceleration and yaw rate held
    for the whole horizon) - not what `ukf` predicts today."""
    rec = study.get("ukf_rollout")
    if rec is None:
        return ("UKF row: the plain CTRA rollout (acceleration and yaw rate held over 6 s); this "
                "JSON predates the rollout decay fitted on validation data "
                "(docs/results/ukf_fit.md), under which today's `ukf` predictor is a different "
                "(stronger) baseline: re-run the study for its row.")
    taus = "; ".join(f"{t}: tau_a {_tau(a)}, tau_w {_tau(w)}"
                     for t, (a, w) in rec["decay_tau_s"].items())
    return f"UKF row: the CTRA rollout with fitted decay ({taus}; docs/results/ukf_fit.md)."


def _tau(v) -> str:
    return "inf (none)" if v is None else f"{v:g} s"
