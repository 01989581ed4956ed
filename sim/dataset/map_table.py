"""The shard map table: `HDMap` <-> Arrow table (one row per map element, geometry as WKB), the
contents of a shard's map.parquet (docs/dataset.md)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import shapely

from sim.hdmap import Centerlines, HDMap, PolygonLayer, POLYGON_LAYERS, StopLines

__all__ = ["map_to_table", "map_from_table"]


def map_to_table(hdmap: HDMap) -> pa.Table:
    """HDMap -> Arrow table (layer, element_id, geometry WKB, tls_id, link_index, kind, allows_*)."""
    rows: dict[str, list] = {k: [] for k in ("layer", "element_id", "geometry", "tls_id",
                                             "link_index", "kind", "allows_vehicle",
                                             "allows_bicycle")}

    def add(layer, eid, geom, tls="", link=-1, kind="", veh=False, bike=False):
        for k, v in zip(rows, (layer, eid, shapely.to_wkb(geom), tls, link, kind, veh, bike)):
            rows[k].append(v)

    for name in POLYGON_LAYERS:
        lay = hdmap.layer(name)
        for p in range(lay.num):
            add(name, lay.element_ids[p], shapely.Polygon(lay.polygon(p)), lay.tls_id[p],
                int(lay.link_index[p]))
    cl = hdmap.centerlines
    for i in range(cl.num):
        add("centerline", cl.lane_ids[i], shapely.LineString(cl.line(i)),
            veh=bool(cl.allows_vehicle[i]), bike=bool(cl.allows_bicycle[i]))
    sl = hdmap.stop_lines
    for i in range(sl.num):
        add("stop_line", sl.element_id[i], shapely.LineString(sl.xy_m[i]), sl.tls_id[i],
            int(sl.link_index[i]), str(sl.kind[i]))
    schema = pa.schema([("layer", pa.string()), ("element_id", pa.string()),
                        ("geometry", pa.binary()), ("tls_id", pa.string()),
                        ("link_index", pa.int32()), ("kind", pa.string()),
                        ("allows_vehicle", pa.bool_()), ("allows_bicycle", pa.bool_())])
    return pa.table(rows, schema=schema).replace_schema_metadata({"name": hdmap.name})


def map_from_table(table: pa.Table) -> HDMap:
    """Inverse of map_to_table."""
    cols = table.to_pydict()
    geoms = shapely.from_wkb(np.array(cols["geometry"], dtype=object))
    layer = np.array(cols["layer"], dtype=object)
    polys = {}
    for name in POLYGON_LAYERS:
        idx = np.flatnonzero(layer == name)
        polys[name] = PolygonLayer.from_list(
            [cols["element_id"][i] for i in idx],
            [np.asarray(geoms[i].exterior.coords)[:-1] for i in idx],
            [cols["tls_id"][i] for i in idx], [cols["link_index"][i] for i in idx])
    idx = np.flatnonzero(layer == "centerline")
    centerlines = Centerlines.from_list([cols["element_id"][i] for i in idx],
                                        [np.asarray(geoms[i].coords) for i in idx],
                                        [cols["allows_vehicle"][i] for i in idx],
                                        [cols["allows_bicycle"][i] for i in idx])
    idx = np.flatnonzero(layer == "stop_line")
    stop_lines = (StopLines.from_list([np.asarray(geoms[i].coords) for i in idx],
                                      [cols["tls_id"][i] for i in idx],
                                      [cols["link_index"][i] for i in idx],
                                      [cols["kind"][i] for i in idx],
                                      [cols["element_id"][i] for i in idx])
                  if len(idx) else StopLines.empty())
    meta = table.schema.metadata or {}
    return HDMap(polys, centerlines, stop_lines, name=meta.get(b"name", b"").decode())
