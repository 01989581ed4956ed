"""Default demand for a network a user brings (`--net`): rates scale with the network's size.

The default rates (`sim.scenario.spec.DEFAULT_DEMAND`: 1200 pedestrians, 900 bicycles, 600 vehicles
per hour) were set for the default 3 x 3 grid, which holds `REFERENCE_KM` of sidewalk, bike lane
and road. A user network gets the same density: pedestrians per km of sidewalk, bicycles per km
of bike lane (per km of road where the network has no bike lanes, as in most OSM imports: the
bicycles then ride on the road), vehicles per km of road, each capped at
`sim.scenario.spec.MAX_RATE_PER_HOUR`. So a town-sized net is not nearly empty.

`net_lane_km(path)` streams the .net.xml(.gz) (no sumolib objects); `scenario_for_user_net(path)`
is `sim.scenario.spec.scenario_for_net` with that demand.
"""

from __future__ import annotations

import dataclasses
import functools
import gzip
import xml.etree.ElementTree as ET
from pathlib import Path

from sim.scenario.spec import DEFAULT_DEMAND, MAX_RATE_PER_HOUR, Scenario, scenario_for_net

__all__ = ["REFERENCE_KM", "demand_for_net", "net_lane_km", "scenario_for_user_net"]

# km of sidewalk / bike lane / road of the default grid (Scenario's default NetworkSpec, built by
# sim.scenario.netbuild with SUMO 1.28: 3 x 3 junctions, 120 m blocks, 60 m arms; every street has all three)
REFERENCE_KM = {"sidewalk": 3.4992, "bike_lane": 3.4992, "road": 3.4992}


def _allows(lane, vclass: str) -> bool:
    allow, disallow = lane.get("allow"), lane.get("disallow")
    if allow is not None:
        return vclass in allow.split() or allow == "all"
    return vclass not in (disallow or "").split()


def _only(lane, vclass: str) -> bool:
    return (lane.get("allow") or "").split() == [vclass]


def net_lane_km(net_file: str | Path) -> dict[str, float]:
    """{"sidewalk", "bike_lane", "road"}: km of pedestrian-only lanes, of bicycle-only lanes, and
    of normal edges with a lane allowing passenger cars (each edge counted once)."""
    net_file = Path(net_file)
    with net_file.open("rb") as raw:
        opener = gzip.open if raw.read(2) == b"\x1f\x8b" else open
    km = {"sidewalk": 0.0, "bike_lane": 0.0, "road": 0.0}
    with opener(net_file, "rb") as f:
        for _, el in ET.iterparse(f, events=("end",)):
            if el.tag != "edge":
                continue
            if not el.get("function"):
                lanes = el.findall("lane")
                for lane in lanes:
                    length_km = float(lane.get("length", 0.0)) / 1000.0
                    if _only(lane, "pedestrian"):
                        km["sidewalk"] += length_km
                    elif _only(lane, "bicycle"):
                        km["bike_lane"] += length_km
                if any(_allows(lane, "passenger") for lane in lanes):
                    km["road"] += float(lanes[0].get("length", 0.0)) / 1000.0
            el.clear()
    return km


def demand_for_net(net_file: str | Path):
    """DEFAULT_DEMAND with its rates scaled to the network (see the module docstring)."""
    km = net_lane_km(net_file)
    bike_km = km["bike_lane"] if km["bike_lane"] > 0 else km["road"]

    def rate(default: float, have_km: float, ref_km: float) -> float:
        return float(min(MAX_RATE_PER_HOUR, round(default * have_km / ref_km, 1)))

    d = DEFAULT_DEMAND
    return dataclasses.replace(
        d, pedestrians_per_hour=rate(d.pedestrians_per_hour, km["sidewalk"],
                                     REFERENCE_KM["sidewalk"]),
        bicycles_per_hour=rate(d.bicycles_per_hour, bike_km, REFERENCE_KM["bike_lane"]),
        vehicles_per_hour=rate(d.vehicles_per_hour, km["road"], REFERENCE_KM["road"]))


@functools.lru_cache(maxsize=8)
def _cached(path: str, mtime_ns: int, size: int) -> Scenario:
    scenario = scenario_for_net(path)
    return dataclasses.replace(scenario, demand=demand_for_net(path))


def scenario_for_user_net(net_path: str | Path) -> Scenario:
    """`scenario_for_net(net_path)` with `demand_for_net` (cached per file version). Raises
    ScenarioError if the file does not exist."""
    path = Path(net_path).expanduser().resolve()
    if not path.is_file():
        return scenario_for_net(path)  # raises the ScenarioError naming --net
    st = path.stat()
    return _cached(str(path), st.st_mtime_ns, st.st_size)
