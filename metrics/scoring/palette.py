"""Colours of the predictors in Rerun recordings: their trajectories and their ADE / FDE / latency
series. `metrics.replay` and `metrics.closed_loop.run` look a label's colour up here and hand it to
the `sim.rerun` log functions; `sim.rerun` itself knows no predictor names (it imports nothing from
`metrics`).

`predictor_rgb(label)`: a fixed colour for the built-in names of PREDICTOR_RGB (a spec's name before
"=", so "fmnet=PATH" is coloured as "fmnet"), a stable hashed one from EXTRA_RGB for any other
label. RGB tuples of ints in 0..255.
"""

from __future__ import annotations

import zlib

__all__ = ["PREDICTOR_RGB", "EXTRA_RGB", "predictor_rgb"]

PREDICTOR_RGB = {"cv": (255, 150, 0), "ukf": (0, 200, 255), "fmnet": (0, 230, 120),
                 "social_lstm": (200, 90, 255), "oracle": (190, 190, 255)}
EXTRA_RGB = ((255, 100, 180), (150, 255, 80), (80, 120, 255), (255, 230, 90), (90, 255, 230))


def predictor_rgb(label: str) -> tuple[int, int, int]:
    """The colour of a predictor label (or spec: "fmnet=PATH" is coloured as "fmnet")."""
    base = label.split("=")[0]
    if base in PREDICTOR_RGB:
        return PREDICTOR_RGB[base]
    return EXTRA_RGB[zlib.crc32(label.encode()) % len(EXTRA_RGB)]
