"""Rerun recordings of a simulation (`.rrd` files): `log_*` functions, arrays in, entities out,
and the per-tick closed-loop recorder. Nothing here knows of models (imports only numpy, rerun,
sim.*): predictions are logged under the names and in the colours their caller gives.

Modules: `recording` (the stream, viewer layout, the one timeline `sim_time`, colours, rasters,
scalars, reading a file back), `static_map` (the HD map, logged once with `static=True`),
`actors` (true and tracked boxes, the ego), `predictions` (uni- and multimodal predictions, the
true future), `recorder` (`ClosedLoopRecorder`, built on them).

Everything is logged in the world frame (SUMO metres, x east, y north); the entity `world`
carries one static y-flip so that Rerun's 2D view shows north up.

Entity paths
    world/map/{layer}          road, junction, walkingarea, sidewalk, crosswalk, bike_lane outlines
    world/map/centerlines      lane centrelines (+ world/map/centerlines/arrows: travel direction)
    world/map/stop_lines       signal stop lines (lane ends, crosswalk entries)
    world/actors/gt            true boxes (outline + nose line to the front), coloured by type
    world/actors/tracked       tracker boxes; .../history 1 s trails; .../velocity arrows
    world/predictions/{name}   one 6 s line strip per predicted VRU, one entity per predictor;
                               a multimodal one (`log_modes`) one strip per mode, its opacity
                               following the mode's probability (label "id #m p=0.42")
    world/predictions/{name}/spread  the per-point spread of each mode as a band (outline of
                               mean +- spread across the path), fainter than its mode
    world/future               true future of the predicted VRUs (valid steps only, on top)
    world/ego                  the ego box; world/ego/route its route (static)
    rasters/{actor_id}         the predictor input raster of an actor (RGB, HWC)
    metrics/...                scalars (time series), e.g. metrics/ade_m/cv

Notes: docs/replay.md.
"""

from sim.rerun.actors import box_outlines, log_actors, log_ego, log_route, log_tracks
from sim.rerun.predictions import log_future, log_modes, log_predictions, mode_alpha, spread_bands
from sim.rerun.recording import (MAP_RGB, TIMELINE, TYPE_RGB, clear_entities, default_blueprint,
                                 log_rasters, log_scalar, log_series_style, new_recording,
                                 raster_path, read_recording, set_time, view_bounds)
from sim.rerun.static_map import log_map

__all__ = [
    "TIMELINE",
    "TYPE_RGB",
    "MAP_RGB",
    "new_recording",
    "default_blueprint",
    "view_bounds",
    "set_time",
    "box_outlines",
    "log_map",
    "log_actors",
    "log_tracks",
    "log_predictions",
    "log_modes",
    "mode_alpha",
    "spread_bands",
    "log_future",
    "log_ego",
    "log_route",
    "log_rasters",
    "clear_entities",
    "log_scalar",
    "log_series_style",
    "raster_path",
    "read_recording",
]
