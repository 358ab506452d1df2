"""Reading SUMO networks (``.net.xml`` or ``.net.xml.gz``) without SUMO: pedestrian graph, geometry.

:func:`pedestrian_network` finds the edges a person can walk on and groups them into components
reachable from each other (walking is undirected). It follows SUMO's intermodal router: where the
network has walking areas, pedestrians move only along the ``<connection>`` elements between
pedestrian lanes (sidewalk - walking area - crossing); in a network without any walking area they
may also change between any two pedestrian edges that meet at a junction.
"""

from __future__ import annotations

import gzip
import io
import os
import xml.etree.ElementTree as ET
import xml.parsers.expat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.errors import DataError
from cosim.world.geo import SumoNetLocation


def open_xml(path: str | os.PathLike[str]) -> io.BufferedIOBase:
    """Open an XML file for reading, transparently gunzipping ``*.gz``."""
    p = Path(path)
    try:
        if p.suffix == ".gz":
            return gzip.open(p, "rb")  # type: ignore[return-value]
        return open(p, "rb")
    except OSError as exc:
        raise DataError(f"cannot read: {exc.strerror or exc}", file=p) from None


def check_well_formed(path: str | os.PathLike[str], what: str = "XML file") -> None:
    """Raise ``DataError`` unless ``path`` is readable, well-formed XML (libsumo crashes on broken XML)."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} not found", file=p)
    parser = xml.parsers.expat.ParserCreate()
    try:
        with open_xml(p) as fh:
            parser.ParseFile(fh)
    except xml.parsers.expat.ExpatError as exc:
        raise DataError(f"{what} is not well-formed XML ({exc})", file=p) from None
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise DataError(f"{what} is unreadable ({exc})", file=p) from None


def net_location(path: str | os.PathLike[str]) -> SumoNetLocation:
    """The ``<location>`` of a network, also for ``.net.xml.gz`` (see :class:`SumoNetLocation`)."""
    return SumoNetLocation.read(path)


def _ped_allowed(allow: str | None, disallow: str | None) -> bool:
    if allow is not None:
        toks = allow.split()
        return "pedestrian" in toks or "all" in toks
    if disallow is not None:
        toks = disallow.split()
        return "pedestrian" not in toks and "all" not in toks
    return True


def _shape(text: str) -> np.ndarray:
    pts = [tuple(float(c) for c in p.split(",")[:2]) for p in text.split()]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 2)


@dataclass
class LaneGeom:
    """Lane outlines in net coordinates, for rasterising streets (``width`` in metres)."""

    shapes: list[np.ndarray] = field(default_factory=list)
    widths: list[float] = field(default_factory=list)
    pedestrian: list[bool] = field(default_factory=list)
    junction_shapes: list[np.ndarray] = field(default_factory=list)


@dataclass
class PedestrianNetwork:
    """Walkable normal edges of a network and their reachability.

    ``edges``/``lengths``: every normal edge with a pedestrian lane (length of its longest one);
    ``component``: a label per edge, equal labels = mutually reachable on foot; ``main``: the label
    of the largest component by walkable length; ``bbox``: each edge's extent in net coordinates."""

    path: str
    edges: list[str]
    lengths: np.ndarray
    component: np.ndarray
    bbox: np.ndarray  # (n, 4) xmin, ymin, xmax, ymax of the edge's pedestrian lanes, net coordinates
    has_walkingareas: bool
    n_crossings: int
    location: SumoNetLocation | None = None
    geometry: LaneGeom | None = None

    @property
    def main(self) -> int:
        if not self.edges:
            return -1
        labels, inv = np.unique(self.component, return_inverse=True)
        return int(labels[np.argmax(np.bincount(inv, weights=self.lengths))])

    @property
    def main_edges(self) -> list[str]:
        m = self.main
        return [e for e, c in zip(self.edges, self.component, strict=True) if c == m]

    @property
    def unreachable_edges(self) -> list[str]:
        m = self.main
        return [e for e, c in zip(self.edges, self.component, strict=True) if c != m]

    @property
    def walkable_length_m(self) -> float:
        return float(self.lengths.sum())

    def inside(self, to_local: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
               bounds: tuple[float, float, float, float]) -> np.ndarray:
        """(n,) bool: edges whose extent, mapped by ``to_local``, lies inside ``bounds`` (x0, y0, x1, y1)."""
        b = self.bbox
        if len(b) == 0:
            return np.zeros(0, bool)
        xa, ya = to_local(b[:, 0], b[:, 1])
        xb, yb = to_local(b[:, 2], b[:, 3])
        x0, y0, x1, y1 = bounds
        ok = np.isfinite(xa) & np.isfinite(xb)
        return ok & (np.minimum(xa, xb) >= x0) & (np.maximum(xa, xb) <= x1) & (np.minimum(ya, yb) >= y0) & (
            np.maximum(ya, yb) <= y1)

    def walk_edges(self, allowed: np.ndarray | None = None) -> np.ndarray:
        """(n,) bool: edges to start and end walks on: the main component (and ``allowed``)."""
        keep = self.component == self.main
        return keep if allowed is None else keep & allowed


def pedestrian_network(path: str | os.PathLike[str], *, geometry: bool = False) -> PedestrianNetwork:
    """Parse a SUMO network into its :class:`PedestrianNetwork` (and lane geometry if asked)."""
    p = Path(path)
    normal: dict[str, tuple[str, str]] = {}  # edge -> (from junction, to junction)
    ped_lanes: dict[str, str] = {}  # pedestrian lane id -> edge id (any function)
    lane_len: dict[str, float] = {}
    lane_box: dict[str, tuple[float, float, float, float]] = {}
    kind: dict[str, str] = {}
    conns: list[tuple[str, str]] = []
    geom = LaneGeom() if geometry else None
    location = None
    cur_edge: str | None = None
    cur_func = ""
    try:
        with open_xml(p) as fh:
            for ev, elem in ET.iterparse(fh, events=("start", "end")):
                tag = elem.tag
                if ev == "start":
                    if tag == "edge":
                        cur_edge = elem.get("id")
                        cur_func = elem.get("function", "")
                        if cur_edge is None:
                            raise DataError("an <edge> without id", file=p, field="edge")
                        kind[cur_edge] = cur_func
                        if not cur_func:
                            normal[cur_edge] = (elem.get("from", ""), elem.get("to", ""))
                    elif tag == "lane" and cur_edge is not None:
                        lid = elem.get("id", "")
                        ped = _ped_allowed(elem.get("allow"), elem.get("disallow"))
                        if ped:
                            ped_lanes[lid] = cur_edge
                            lane_len[lid] = float(elem.get("length", "0"))
                            if not cur_func and elem.get("shape"):
                                sh = _shape(elem.get("shape", ""))
                                box = (sh[:, 0].min(), sh[:, 1].min(), sh[:, 0].max(), sh[:, 1].max())
                                old = lane_box.get(cur_edge)
                                lane_box[cur_edge] = box if old is None else (
                                    min(old[0], box[0]), min(old[1], box[1]), max(old[2], box[2]), max(old[3], box[3]))
                        if geom is not None and cur_func != "internal" and elem.get("shape"):
                            geom.shapes.append(_shape(elem.get("shape", "")))
                            geom.widths.append(float(elem.get("width", "3.2")))
                            geom.pedestrian.append(ped)
                    continue
                if tag == "edge":
                    cur_edge = None
                    elem.clear()
                elif tag == "location" and location is None:
                    location = SumoNetLocation.from_element(elem, p)
                elif tag == "connection":
                    f, t = elem.get("from"), elem.get("to")
                    if f is not None and t is not None:
                        conns.append((f"{f}_{elem.get('fromLane', '0')}", f"{t}_{elem.get('toLane', '0')}"))
                    elem.clear()
                elif tag == "junction":
                    if geom is not None and elem.get("type") != "internal" and elem.get("shape"):
                        geom.junction_shapes.append(_shape(elem.get("shape", "")))
                    elem.clear()
                elif tag in ("lane", "request"):
                    elem.clear()
    except ET.ParseError as exc:
        raise DataError(f"not a valid SUMO network (XML error: {exc})", file=p) from None
    except (OSError, EOFError) as exc:
        raise DataError(f"cannot read SUMO network: {exc}", file=p) from None
    except ValueError as exc:
        raise DataError(f"bad number in SUMO network: {exc}", file=p) from None
    if location is None:
        raise DataError("no <location> element: not a SUMO network", file=p, field="location")

    # union-find over every edge with a pedestrian lane (normal, walkingarea, crossing)
    nodes = sorted({e for e in ped_lanes.values() if kind.get(e, "") in ("", "walkingarea", "crossing")})
    index = {e: i for i, e in enumerate(nodes)}
    parent = np.arange(len(nodes))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return int(i)

    def union(a: int, b: int) -> None:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)

    for fl, tl in conns:
        fe, te = ped_lanes.get(fl), ped_lanes.get(tl)
        if fe is not None and te is not None and fe in index and te in index:
            union(index[fe], index[te])
    has_wa = any(k == "walkingarea" for k in kind.values())
    if not has_wa:  # SUMO lets pedestrians change between all pedestrian edges at a junction
        at_node: dict[str, int] = {}
        for e, (fj, tj) in normal.items():
            if e not in index:
                continue
            for j in (fj, tj):
                if j in at_node:
                    union(index[e], at_node[j])
                else:
                    at_node[j] = index[e]

    edge_len: dict[str, float] = {}
    for lid, e in ped_lanes.items():
        if e in normal:
            edge_len[e] = max(edge_len.get(e, 0.0), lane_len[lid])
    edges = sorted(edge_len)
    comp = np.array([find(index[e]) for e in edges], dtype=np.int64)
    nan4 = (np.nan,) * 4
    bbox = np.array([lane_box.get(e, nan4) for e in edges], dtype=np.float64).reshape(-1, 4)
    return PedestrianNetwork(str(p), edges, np.array([edge_len[e] for e in edges]), comp, bbox, has_wa,
                             sum(1 for k in kind.values() if k == "crossing"), location, geom)


def strip_xml_header(path: str | os.PathLike[str]) -> None:
    """Remove the ``<!-- generated on DATE by ... -->`` comment SUMO tools write, for byte-stable files.

    Handles plain and ``.gz`` files (rewritten with mtime 0)."""
    p = Path(path)
    with open_xml(p) as fh:
        data = fh.read()
    start = data.find(b"<!-- generated on")
    if start >= 0:
        end = data.find(b"-->", start)
        if end >= 0:
            data = data[:start] + data[end + 3:].lstrip(b"\r\n")
    write_bytes(p, data)


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data``; gzip it deterministically (no name, mtime 0) when ``path`` ends in ``.gz``."""
    if path.suffix == ".gz":
        with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                                    compresslevel=9) as gz:
            gz.write(data)
    else:
        path.write_bytes(data)
