"""Scenarios from OpenStreetMap extracts and from existing SUMO networks.

:func:`build_osm`: ``.osm``/``.osm.gz`` -> netconvert with SUMO's pedestrian typemaps and the
osmWebWizard options (sidewalks from OSM tags and guessed, guessed crossings; never
``--osm.crossings``, which segfaults on real extracts in SUMO 1.28), projected straight into the
scenario's local transverse Mercator frame. Pedestrian edges that cannot be reached on foot from the
main walkable component are removed (a second netconvert pass) so that every walkable edge of the
result is reachable. Buildings from the same file are rasterised into the DSM with ``height``, else
``building:levels`` x 3 m, else a default height; or a real DSM file is referenced instead.
:func:`build_from_net`: the same around a given ``.net.xml`` (no buildings unless a DSM is given).
"""

from __future__ import annotations

import math
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyproj

from cosim.errors import DataError
from cosim.scenarios.raster import Grid, polygon_cells
from cosim.scenarios.scenario_files import BuildReport, ScenarioParams, finish_scenario, rel_posix
from cosim.traffic.netfile import (
    PedestrianNetwork,
    check_well_formed,
    net_location,
    open_xml,
    pedestrian_network,
    strip_xml_header,
    write_bytes,
)
from cosim.traffic.sumo_tools import binary, run_tool, typemap
from cosim.world.dsm import load_dsm
from cosim.world.geo import GeoFrame, SumoFrame
from cosim.world.rasters import write_geotiff

#: typemaps and options of SUMO's osmWebWizard / osmBuild for a pedestrian-ready network
OSM_TYPEMAPS = ("osmNetconvert.typ.xml", "osmNetconvertUrbanDe.typ.xml", "osmNetconvertPedestrians.typ.xml")
OSM_OPTIONS = ("--geometry.remove", "--ramps.guess", "--junctions.join", "--tls.guess-signals",
               "--tls.discard-simple", "--tls.join", "--tls.default-type", "actuated", "--crossings.guess",
               "--osm.sidewalks", "--sidewalks.guess", "--output.original-names", "--output.street-names")
LEVEL_M = 3.0


@dataclass(frozen=True)
class OsmBuilding:
    outer: np.ndarray  # (n, 2) local x, y
    holes: tuple[np.ndarray, ...]
    height_m: float
    source: str  # "height", "levels" or "default"


def tmerc_proj(frame: GeoFrame) -> str:
    """The PROJ string of the scenario's local frame (netconvert ``--proj``)."""
    return (f"+proj=tmerc +lat_0={frame.lat0!r} +lon_0={frame.lon0!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 "
            "+units=m +no_defs")


# ---- OSM reading --------------------------------------------------------------------------------

_NUM = re.compile(r"[-+]?\d+(?:[.,]\d+)?")


def parse_length_m(text: str | None) -> float | None:
    """OSM length values: ``"12"``, ``"12.5 m"``, ``"40'"``, ``"40 ft"``, ``"12;15"`` (first) -> metres."""
    if not text:
        return None
    m = _NUM.search(text)
    if not m:
        return None
    v = float(m.group().replace(",", "."))
    low = text.lower()
    if "ft" in low or "'" in low or "feet" in low:
        v *= 0.3048
    return v if v > 0 and math.isfinite(v) else None


def building_height(tags: dict[str, str], default_m: float) -> tuple[float, str]:
    """Height from ``height``, else ``building:levels`` (+ ``roof:levels``) x 3 m, else ``default_m``."""
    h = parse_length_m(tags.get("height"))
    if h is not None:
        return h, "height"
    lv = parse_length_m(tags.get("building:levels"))
    if lv is not None:
        roof = parse_length_m(tags.get("roof:levels")) or 0.0
        return (lv + roof) * LEVEL_M, "levels"
    return default_m, "default"


def osm_bounds(path: Path) -> tuple[float, float, float, float]:
    """(minlon, minlat, maxlon, maxlat) from ``<bounds>``, else from the nodes."""
    lons: list[float] = []
    lats: list[float] = []
    try:
        with open_xml(path) as fh:
            for _ev, el in ET.iterparse(fh, events=("start",)):
                if el.tag == "bounds":
                    try:
                        return (float(el.get("minlon", "")), float(el.get("minlat", "")),
                                float(el.get("maxlon", "")), float(el.get("maxlat", "")))
                    except ValueError:
                        raise DataError("bad <bounds> element", file=path, field="bounds") from None
                if el.tag == "node" and el.get("lat") is not None:
                    lons.append(float(el.get("lon", "nan")))
                    lats.append(float(el.get("lat", "nan")))
                elif el.tag in ("way", "relation"):
                    break
    except ET.ParseError as exc:
        raise DataError(f"not a valid OSM file (XML error: {exc})", file=path) from None
    except ValueError as exc:
        raise DataError(f"bad node coordinate: {exc}", file=path) from None
    if not lons:
        raise DataError("no <bounds> and no nodes: not an OSM extract", file=path)
    return min(lons), min(lats), max(lons), max(lats)


def _rings(seqs: list[list[int]]) -> list[list[int]]:
    """Join way node sequences sharing end nodes into closed rings (open leftovers are dropped)."""
    rings: list[list[int]] = []
    todo = [list(s) for s in seqs if len(s) >= 2]
    while todo:
        cur = todo.pop(0)
        changed = True
        while cur[0] != cur[-1] and changed:
            changed = False
            for i, s in enumerate(todo):
                if s[0] == cur[-1]:
                    cur += s[1:]
                elif s[-1] == cur[-1]:
                    cur += s[::-1][1:]
                elif s[-1] == cur[0]:
                    cur = s[:-1] + cur
                elif s[0] == cur[0]:
                    cur = s[::-1][:-1] + cur
                else:
                    continue
                todo.pop(i)
                changed = True
                break
        if cur[0] == cur[-1] and len(cur) >= 4:
            rings.append(cur)
    return rings


def read_osm_buildings(path: Path, frame: GeoFrame, default_height_m: float = 10.0) -> list[OsmBuilding]:
    """Building outlines (ways and multipolygon relations tagged ``building``/``building:part``)."""
    node_ids: list[int] = []
    node_ll: list[tuple[float, float]] = []
    ways: dict[int, list[int]] = {}
    tagged: list[tuple[str, int, dict[str, str]]] = []  # (kind, id, tags)
    rel_members: dict[int, list[tuple[int, str]]] = {}
    try:
        with open_xml(path) as fh:
            for _ev, el in ET.iterparse(fh, events=("end",)):
                tag = el.tag
                if tag == "node":
                    try:
                        node_ids.append(int(el.get("id", "")))
                        node_ll.append((float(el.get("lon", "")), float(el.get("lat", ""))))
                    except ValueError:
                        pass
                    el.clear()
                elif tag == "way":
                    wid = int(el.get("id", "0"))
                    ways[wid] = [int(nd.get("ref", "0")) for nd in el.findall("nd")]
                    tags = {t.get("k", ""): t.get("v", "") for t in el.findall("tag")}
                    if _is_building(tags):
                        tagged.append(("way", wid, tags))
                    el.clear()
                elif tag == "relation":
                    tags = {t.get("k", ""): t.get("v", "") for t in el.findall("tag")}
                    if _is_building(tags) and tags.get("type") in ("multipolygon", "building"):
                        rid = int(el.get("id", "0"))
                        rel_members[rid] = [(int(m.get("ref", "0")), m.get("role", "outer"))
                                            for m in el.findall("member") if m.get("type") == "way"]
                        tagged.append(("relation", rid, tags))
                    el.clear()
    except ET.ParseError as exc:
        raise DataError(f"not a valid OSM file (XML error: {exc})", file=path) from None
    if not node_ids:
        return []
    ids = np.array(node_ids, dtype=np.int64)
    ll = np.array(node_ll)
    x, y = frame.to_local(ll[:, 0], ll[:, 1])
    order = np.argsort(ids, kind="stable")
    ids_sorted = ids[order]

    def coords(refs: list[int]) -> np.ndarray | None:
        r = np.asarray(refs, dtype=np.int64)
        pos = np.searchsorted(ids_sorted, r)
        pos = np.clip(pos, 0, len(ids_sorted) - 1)
        if not np.all(ids_sorted[pos] == r):  # a node outside the extract
            return None
        k = order[pos]
        return np.column_stack([x[k], y[k]])

    out: list[OsmBuilding] = []
    for kind, oid, tags in tagged:
        h, src = building_height(tags, default_height_m)
        if kind == "way":
            refs = ways.get(oid, [])
            if len(refs) >= 4 and refs[0] == refs[-1]:
                ring = coords(refs)
                if ring is not None:
                    out.append(OsmBuilding(ring, (), h, src))
            continue
        members = rel_members.get(oid, [])
        outers = _rings([ways[m] for m, role in members if role != "inner" and m in ways])
        inners = _rings([ways[m] for m, role in members if role == "inner" and m in ways])
        holes = tuple(c for c in (coords(r) for r in inners) if c is not None)
        for r in outers:
            ring = coords(r)
            if ring is not None:
                out.append(OsmBuilding(ring, holes, h, src))
    return out


def _is_building(tags: dict[str, str]) -> bool:
    b = tags.get("building") or tags.get("building:part")
    return bool(b) and b != "no"


def rasterise_buildings(blds: list[OsmBuilding], grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """(height (ny, nx) float32, label (ny, nx) int); taller buildings win where outlines overlap."""
    height = np.zeros(grid.shape, np.float32)
    label = np.zeros(grid.shape, np.int64)
    for i in np.argsort([b.height_m for b in blds], kind="stable"):
        b = blds[int(i)]
        got = polygon_cells(grid, b.outer, list(b.holes))
        if got is None:
            continue
        rs, cs, inside = got
        height[rs, cs][inside] = b.height_m
        label[rs, cs][inside] = int(i) + 1
    return height, label


# ---- networks -----------------------------------------------------------------------------------

def netconvert_osm(osm: Path, out_net: Path, frame: GeoFrame, keep_lonlat: tuple[float, float, float, float],
                   tmp: Path) -> None:
    """OSM -> SUMO network in the local frame (net xy = local xy), header-free, gzip if ``.gz``."""
    raw = tmp / "osm.net.xml"
    types = ",".join(str(typemap(t)) for t in OSM_TYPEMAPS)
    run_tool([binary("netconvert"), "--osm-files", osm.resolve(), "--type-files", types, *OSM_OPTIONS,
              "--proj", tmerc_proj(frame), "--offset.disable-normalization",
              "--keep-edges.in-geo-boundary", ",".join(f"{v:.7f}" for v in keep_lonlat),
              "--no-warnings", "--output-file", raw], what="netconvert", file=osm)
    if not raw.is_file() or raw.stat().st_size == 0:
        raise DataError("netconvert wrote no network", file=osm)
    strip_xml_header(raw)
    write_bytes(out_net, raw.read_bytes())


def prune_unreachable(net: Path, source: Path, tmp: Path, rounds: int = 3) -> tuple[PedestrianNetwork, int]:
    """Remove walkable edges not reachable on foot from the main component (netconvert ``-s``).

    Returns the final network (with geometry) and how many edges were removed."""
    removed = 0
    for _ in range(rounds):
        ped = pedestrian_network(net, geometry=True)
        if not ped.edges:
            raise DataError("no walkable edge in the area (no lane allows pedestrians)", file=source)
        bad = ped.unreachable_edges
        if not bad:
            return ped, removed
        lst = tmp / "remove.txt"
        lst.write_text("\n".join(bad) + "\n", encoding="utf-8")
        fixed = tmp / "pruned.net.xml"
        run_tool([binary("netconvert"), "-s", net.resolve(), "--remove-edges.input-file", lst,
                  "--no-warnings", "--output-file", fixed], what="netconvert (removing unreachable sidewalks)",
                 file=source)
        strip_xml_header(fixed)
        write_bytes(net, fixed.read_bytes())
        removed += len(bad)
    ped = pedestrian_network(net, geometry=True)
    if ped.unreachable_edges:
        raise DataError(f"{len(ped.unreachable_edges)} walkable edges stay unreachable after pruning",
                        file=source)
    return ped, removed


# ---- scenario builders --------------------------------------------------------------------------

def _area_from_lonlat(frame: GeoFrame, box: tuple[float, float, float, float], res: float
                      ) -> tuple[float, float, float, float]:
    lo0, la0, lo1, la1 = box
    x, y = frame.to_local(np.array([lo0, lo1, lo1, lo0]), np.array([la0, la0, la1, la1]))
    x0, x1 = max(x[0], x[3]), min(x[1], x[2])
    y0, y1 = max(y[0], y[1]), min(y[2], y[3])
    snap = lambda v, f: float(f(v / res) * res)  # noqa: E731
    return snap(x0, math.ceil), snap(y0, math.ceil), snap(x1, math.floor), snap(y1, math.floor)


def _dsm_from_file(p: ScenarioParams, out: Path, frame: GeoFrame, bounds: tuple[float, float, float, float],
                   dsm: Path, kind: str, dem: Path | None, crs: str | None) -> tuple[np.ndarray, np.ndarray, dict]:
    d = load_dsm(dsm, frame, bounds, p.res_m, kind=kind, dem=dem, crs=crs)
    table: dict = {"file": rel_posix(dsm, out), "kind": kind}
    if dem is not None:
        table["dem"] = rel_posix(dem, out)
    if crs is not None:
        table["crs"] = crs
    table["resolution_m"] = p.res_m
    return d.object_height_m, d.ground_m, table


def build_osm(out_dir: str | Path, osm: str | Path, params: ScenarioParams | None = None, *,
              name: str | None = None, origin: tuple[float, float] | None = None,
              area: tuple[float, float, float, float] | None = None, dsm: str | Path | None = None,
              dsm_kind: str = "surface", dem: str | Path | None = None, dsm_crs: str | None = None,
              cells: str | Path | None = None, cells_margin_m: float = 0.0,
              default_height_m: float = 10.0) -> BuildReport:
    """A scenario from an OSM extract. ``origin`` (lat, lon) defaults to the extract's south-west
    corner, ``area`` (local x0, y0, x1, y1) to the extract's bounds; ``dsm`` replaces the OSM
    buildings by a real DSM; ``cells`` (an OpenCellID CSV) gives the BS sites within the area,
    else rooftop sites are generated."""
    p = params or ScenarioParams()
    p.check()
    osm = Path(osm)
    check_well_formed(osm, "OSM file")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    box = osm_bounds(osm)
    frame = GeoFrame(box[1], box[0]) if origin is None else GeoFrame(*origin)
    bounds = area or _area_from_lonlat(frame, box, p.res_m)
    if not (bounds[2] - bounds[0] >= 10 * p.res_m and bounds[3] - bounds[1] >= 10 * p.res_m):
        raise DataError(f"the area {bounds} is too small", file=osm, field="bounds")
    lon, lat = frame.to_wgs84(np.array([bounds[0] - 30, bounds[2] + 30]), np.array([bounds[1] - 30, bounds[3] + 30]))
    net_path = out / "osm.net.xml.gz"
    with tempfile.TemporaryDirectory(prefix="cosim-osm-") as tmp:
        netconvert_osm(osm, net_path, frame, (float(lon[0]), float(lat[0]), float(lon[1]), float(lat[1])), Path(tmp))
        ped, removed = prune_unreachable(net_path, osm, Path(tmp))
    grid = Grid.over(bounds, p.res_m)
    facts = {"streets": f"{len(ped.edges)} walkable edges ({ped.walkable_length_m / 1000:.1f} km), "
                        f"{ped.n_crossings} crossings; {removed} unreachable edges removed"}
    files = [net_path]
    if dsm is None:
        blds = read_osm_buildings(osm, frame, default_height_m)
        height, label = rasterise_buildings(blds, grid)
        dsm_path = out / "dsm.tif"
        write_geotiff(dsm_path, np.ascontiguousarray(height[::-1]), bounds[0], bounds[3], p.res_m, p.res_m)
        files.append(dsm_path)
        ground = None
        dsm_table: dict = {"file": dsm_path.name, "kind": "surface", "crs": "local", "resolution_m": p.res_m}
        src = {s: sum(1 for b in blds if b.source == s) for s in ("height", "levels", "default")}
        facts["buildings"] = (f"{len(blds)} from OSM ({src['height']} by height, {src['levels']} by levels, "
                              f"{src['default']} at {default_height_m:g} m) on {100 * (height > 0).mean():.1f}% "
                              "of the area")
    else:
        height, ground, dsm_table = _dsm_from_file(p, out, frame, bounds, Path(dsm), dsm_kind,
                                                   None if dem is None else Path(dem), dsm_crs)
        label = None
        facts["buildings"] = f"from {Path(dsm).name} ({dsm_kind})"
    return finish_scenario(
        out, p, name=name or out.name, description=f"from OpenStreetMap extract {osm.name}",
        header=f"Generated by cosim.scenarios.osm.build_osm from {osm.name}, seed {p.seed}.",
        frame=frame, bounds=bounds, net_path=net_path, offset_m=(0.0, 0.0), ped=ped,
        to_local=lambda x, y: (x, y), obj_h=height, ground=ground, label=label, dsm_table=dsm_table,
        cells_in=None if cells is None else Path(cells), cells_out=out / "cells.csv",
        cells_margin_m=cells_margin_m, files=files, facts=facts)


def build_from_net(out_dir: str | Path, net: str | Path, params: ScenarioParams | None = None, *,
                   name: str | None = None, origin: tuple[float, float] | None = None,
                   dsm: str | Path | None = None, dsm_kind: str = "surface", dem: str | Path | None = None,
                   dsm_crs: str | None = None, cells: str | Path | None = None,
                   cells_margin_m: float = 0.0) -> BuildReport:
    """A scenario around an existing SUMO network (copied, gzip'd). A georeferenced network puts the
    origin at its south-west corner; an unreferenced one needs ``origin`` (lat, lon) of its
    ``convBoundary`` corner. Walks stay in the main walkable component (the network is not changed)."""
    p = params or ScenarioParams()
    p.check()
    src = Path(net)
    check_well_formed(src, "SUMO network")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loc = net_location(src)
    ox, oy = loc.net_offset
    cx0, cy0, cx1, cy1 = loc.conv_boundary
    if loc.georeferenced:
        try:
            inv = pyproj.Transformer.from_crs(pyproj.CRS.from_proj4(loc.proj), "EPSG:4326", always_xy=True)
        except pyproj.exceptions.CRSError as exc:
            raise DataError(f"unusable projParameter: {exc}", file=src, field="location.projParameter") from None
        lon, lat = inv.transform(np.array([cx0, cx1, cx1, cx0]) - ox, np.array([cy0, cy0, cy1, cy1]) - oy)
        frame = GeoFrame(float(np.min(lat)), float(np.min(lon))) if origin is None else GeoFrame(*origin)
        offset = (0.0, 0.0)
    else:
        if origin is None:
            raise DataError("the network has no geo-reference (projParameter \"!\"): give the origin "
                            "(lat, lon) of its south-west corner", file=src, field="location")
        frame = GeoFrame(*origin)
        offset = (ox - cx0, oy - cy0)  # local = net xy - convBoundary corner
    net_path = out / (src.name.removesuffix(".gz").removesuffix(".net.xml") + ".net.xml.gz")
    if net_path.resolve() != src.resolve():
        with open_xml(src) as fh:
            write_bytes(net_path, fh.read())
    ped = pedestrian_network(net_path, geometry=True)
    if not ped.edges:
        raise DataError("no walkable edge (no lane allows pedestrians)", file=src)
    sframe = SumoFrame(loc, frame, offset)
    x, y = sframe.to_local(np.array([cx0, cx1, cx1, cx0]), np.array([cy0, cy0, cy1, cy1]))
    res = p.res_m
    bounds = (math.floor(x.min() / res) * res, math.floor(y.min() / res) * res,
              math.ceil(x.max() / res) * res, math.ceil(y.max() / res) * res)
    grid = Grid.over(bounds, res)
    facts = {"streets": f"{len(ped.edges)} walkable edges ({ped.walkable_length_m / 1000:.1f} km), "
                        f"{ped.n_crossings} crossings; {len(ped.unreachable_edges)} edges outside the main "
                        "walkable component (not used for walks)"}
    files = [net_path]
    if dsm is None:
        height = np.zeros(grid.shape, np.float32)
        ground = None
        dsm_path = out / "dsm.tif"
        write_geotiff(dsm_path, height.astype(np.uint8), bounds[0], bounds[3], res, res)
        files.append(dsm_path)
        dsm_table: dict = {"file": dsm_path.name, "kind": "surface", "crs": "local", "resolution_m": res}
        facts["buildings"] = "none (flat DSM)"
    else:
        height, ground, dsm_table = _dsm_from_file(p, out, frame, bounds, Path(dsm), dsm_kind,
                                                   None if dem is None else Path(dem), dsm_crs)
        facts["buildings"] = f"from {Path(dsm).name} ({dsm_kind})"
    return finish_scenario(
        out, p, name=name or out.name, description=f"from SUMO network {src.name}",
        header=f"Generated by cosim.scenarios.osm.build_from_net from {src.name}, seed {p.seed}.",
        frame=frame, bounds=bounds, net_path=net_path, offset_m=offset, ped=ped, to_local=sframe.to_local,
        obj_h=height, ground=ground, label=None, dsm_table=dsm_table,
        cells_in=None if cells is None else Path(cells), cells_out=out / "cells.csv",
        cells_margin_m=cells_margin_m, files=files, facts=facts)
