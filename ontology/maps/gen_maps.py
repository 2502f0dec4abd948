#!/usr/bin/env python3
"""Writes map1.toml, map2.toml and map3.toml (the built-in floor maps).

Run it from this folder (`python3 gen_maps.py`) after changing a layout; the
TOML files it writes are committed and embedded in the binary, the script is
not used at build or run time. It also prints a few checks (node counts,
connectivity, how many port pairs have a second route, where map1's rough
zone sits) so that a layout change can be judged before the Rust tests run.

A layout is a grid of aisles (columns, running north-south) and cross-aisles
(rows, running east-west). Racks block some grid segments; ports and chargers
sit on corridor segments (splitting them) so that a station never hangs on a
dead end.

Masks, one string per row (west to east) or column (south to north), one
character per grid segment:
  '-' / '|'  two-way corridor     '#'  blocked by a rack
  '>' / '^'  one-way east / north '<' / 'v'  one-way west / south
"""

import heapq
import textwrap
import math
from itertools import permutations


def fmt(v):
    v = round(v, 3)
    return repr(float(v))


class Layout:
    def __init__(self, name, title, xs, ys, hmask, vmask):
        self.name, self.title = name, title
        self.xs, self.ys = xs, ys
        assert len(hmask) == len(ys) and all(len(r) == len(xs) - 1 for r in hmask), name
        assert len(vmask) == len(xs) and all(len(c) == len(ys) - 1 for c in vmask), name
        self.hmask, self.vmask = hmask, vmask
        self.stations = []  # (id, kind, ("h"|"v", i, j), frac)
        self.zones = []  # (id, roughness, comment)
        self.zone_of = {}  # segment key -> zone id
        self.region = None  # fn(x, y) -> region id
        self.notes = []

    def junction(self, c, r):
        return f"j_{c}_{r}"

    def station(self, sid, kind, seg, frac=0.5):
        self.stations.append((sid, kind, seg, frac))

    def build(self):
        nodes = []  # dict(id, x, y, kind)
        for r, y in enumerate(self.ys):
            for c, x in enumerate(self.xs):
                nodes.append(dict(id=self.junction(c, r), x=x, y=y, kind="junction"))
        # segments: key -> (a, b, mask char, group comment)
        segs = []
        for r, row in enumerate(self.hmask):
            for c, ch in enumerate(row):
                if ch != "#":
                    segs.append((("h", c, r), self.junction(c, r), self.junction(c + 1, r), ch))
        for c, col in enumerate(self.vmask):
            for r, ch in enumerate(col):
                if ch != "#":
                    segs.append((("v", c, r), self.junction(c, r), self.junction(c, r + 1), ch))
        pos = {n["id"]: (n["x"], n["y"]) for n in nodes}
        split = {}
        stations = []
        for sid, kind, seg, frac in self.stations:
            key = [s for s in segs if s[0] == seg]
            assert key, (self.name, sid, seg)
            _, a, b, _ = key[0]
            (ax, ay), (bx, by) = pos[a], pos[b]
            x, y = ax + (bx - ax) * frac, ay + (by - ay) * frac
            assert seg not in split, (self.name, sid)
            split[seg] = sid
            stations.append(dict(id=sid, x=x, y=y, kind=kind))
            pos[sid] = (x, y)
        edges = []  # (origin, dest, both, zone, seg)
        for seg, a, b, ch in segs:
            zone = self.zone_of.get(seg)
            forward = ch in "-|>^"
            backward = ch in "-|<v"
            chain = [a, split[seg], b] if seg in split else [a, b]
            for u, v in zip(chain, chain[1:]):
                if forward and backward:
                    edges.append((u, v, True, zone, seg))
                elif forward:
                    edges.append((u, v, False, zone, seg))
                else:
                    edges.append((v, u, False, zone, seg))
        nodes = stations + nodes
        for n in nodes:
            n["region"] = self.region(n["x"], n["y"]) if self.region else None
        self.nodes, self.edges, self.pos = nodes, edges, pos
        return self

    # ---- checks ----------------------------------------------------------
    def directed(self):
        out = []
        for u, v, both, zone, _ in self.edges:
            length = math.dist(self.pos[u], self.pos[v])
            out.append((u, v, length, zone))
            if both:
                out.append((v, u, length, zone))
        return out

    def dijkstra(self, src, dst, edges, rough):
        adj = {}
        for u, v, length, zone in edges:
            cost = length * (rough.get(zone, 1.0))
            adj.setdefault(u, []).append((v, cost, (u, v)))
        dist, prev = {src: 0.0}, {}
        heap = [(0.0, src)]
        while heap:
            d, u = heapq.heappop(heap)
            if u == dst:
                path, n = [], dst
                while n != src:
                    path.append(prev[n])
                    n = prev[n][0]
                return d, path[::-1]
            if d > dist.get(u, math.inf):
                continue
            for v, c, e in adj.get(u, []):
                if d + c < dist.get(v, math.inf) - 1e-12:
                    dist[v] = d + c
                    prev[v] = e
                    heapq.heappush(heap, (d + c, v))
        return None

    def report(self):
        ports = [n["id"] for n in self.nodes if n["kind"] == "port"]
        edges = self.directed()
        rough = {z: r for z, r, _ in self.zones if r}
        pairs = list(permutations(ports, 2))
        two, flips, on_rough = 0, 0, 0
        for a, b in pairs:
            res = self.dijkstra(a, b, edges, {})
            assert res, (self.name, a, b, "unreachable")
            _, path = res
            used = set(path) | {(v, u) for u, v in path}
            rest = [e for e in edges if (e[0], e[1]) not in used]
            if self.dijkstra(a, b, rest, {}):
                two += 1
            zones = {z for u, v, _, z in edges if (u, v) in set(path)}
            if zones & set(rough):
                on_rough += 1
                _, rpath = self.dijkstra(a, b, edges, rough)
                if rpath != path:
                    flips += 1
        print(f"{self.name}: {len(self.nodes)} nodes, {len(edges)} directed edges, "
              f"{len(ports)} ports, two routes for {two}/{len(pairs)} pairs"
              + (f", rough zone on {on_rough} shortest routes, {flips} of which "
                 f"change when the roughness is known" if rough else ""))
        xs = [n["x"] for n in self.nodes]
        ys = [n["y"] for n in self.nodes]
        print(f"  bounds x {min(xs)}..{max(xs)}, y {min(ys)}..{max(ys)}")
        if self.region:
            regions = {}
            for n in self.nodes:
                if n["kind"] == "port":
                    regions.setdefault(n["region"], []).append(n["id"])
            print("  ports per region:", {k: len(v) for k, v in sorted(regions.items())})

    # ---- output ----------------------------------------------------------
    def picture(self):
        """ASCII plan, north up: + junction, P port, C charger, # rack."""
        kind = {s["id"]: s["kind"] for s in self.nodes}
        split = {seg: sid for sid, _, seg, _ in self.stations}
        ncols = len(self.xs)
        lines = []
        for r in reversed(range(len(self.ys))):
            row = ""
            for c in range(ncols):
                row += "+"
                if c < ncols - 1:
                    ch = self.hmask[r][c]
                    mid = {"-": "-", ">": ">", "<": "<", "#": "#"}[ch]
                    seg = ("h", c, r)
                    if seg in split:
                        mid = "P" if kind[split[seg]] == "port" else "C"
                    elif self.zone_of.get(seg):
                        mid = "~"
                    row += f" {mid} "
            lines.append(row.rstrip())
            if r > 0:
                row = ""
                for c in range(ncols):
                    ch = self.vmask[c][r - 1]
                    mid = {"|": "|", "^": "^", "v": "v", "#": "#"}[ch]
                    seg = ("v", c, r - 1)
                    if seg in split:
                        mid = "P" if kind[split[seg]] == "port" else "C"
                    elif self.zone_of.get(seg):
                        mid = "~"
                    row += mid + ("   " if c < ncols - 1 else "")
                lines.append(row.rstrip())
        return lines

    def toml(self):
        out = ["# " + line for line in textwrap.wrap(f"{self.name}: {self.title}", 74)]
        out += ["#",
               "# Generated by gen_maps.py (edit the layout there and re-run it).",
               "# Positions in metres, x east, y north; edge lengths are the straight",
               "# distance between the two nodes. Plan, north up (+ junction, P port,",
               "# C charger, # rack, ~ rough floor, > < ^ v one-way):", "#"]
        out += ["#   " + line for line in self.picture()]
        out += ["#"] + [f"# {n}" for n in self.notes] + ["", f'name = "{self.name}"', ""]
        if self.zones:
            out.append("zones = [")
            for z, rough, comment in self.zones:
                r = f", roughness = {fmt(rough)}" if rough else ""
                out.append(f'  {{ id = "{z}"{r} }},  # {comment}')
            out += ["]", ""]
        out.append("nodes = [")
        groups = [("ports and chargers", [n for n in self.nodes if n["kind"] != "junction"])]
        for r, y in enumerate(self.ys):
            groups.append((f"cross-aisle {r} (y = {fmt(y)}): junctions j_<aisle>_{r}",
                           [n for n in self.nodes if n["kind"] == "junction" and n["y"] == y]))
        for title, ns in groups:
            out.append(f"  # {title}")
            for n in ns:
                parts = [f'id = "{n["id"]}"', f'x = {fmt(n["x"])}', f'y = {fmt(n["y"])}']
                if n["kind"] != "junction":
                    parts.append(f'kind = "{n["kind"]}"')
                if n["region"]:
                    parts.append(f'region = "{n["region"]}"')
                out.append("  { " + ", ".join(parts) + " },")
        out += ["]", "", "edges = ["]
        sections = [("cross-aisles, west to east", "h"), ("aisles, south to north", "v")]
        for title, kind in sections:
            out.append(f"  # {title}")
            for u, v, both, zone, seg in self.edges:
                if seg[0] != kind:
                    continue
                parts = [f'origin = "{u}"', f'dest = "{v}"']
                if both:
                    parts.append("bidirectional = true")
                if zone:
                    parts.append(f'zone = "{zone}"')
                out.append("  { " + ", ".join(parts) + " },")
        out += ["]", ""]
        return "\n".join(out)


def map1():
    m = Layout(
        "map1",
        "small labyrinth floor, 15 m x 8.5 m, 7 ports; a worn, wet cross-aisle "
        "(zone wet_aisle) is the short way between the west and east halves",
        xs=[0.0, 3.0, 6.0, 9.0, 12.0, 15.0],
        ys=[0.0, 3.0, 5.0, 8.5],
        hmask=["--#--",
               "-----",
               "-#-#-",
               "-----"],
        vmask=["|||", "|#|", "|||", "||#", "|||", "|||"],
    )
    m.zone_of = {("h", c, 1): "wet_aisle" for c in range(0, 5)}
    m.zones.append(("wet_aisle", 1.5, "the short cross-aisle: worn and often wet"))
    m.station("p1", "port", ("h", 0, 0))
    m.station("p2", "port", ("h", 1, 0))
    m.station("p3", "port", ("h", 3, 0))
    m.station("p4", "port", ("h", 4, 0))
    m.station("p5", "port", ("h", 0, 3))
    m.station("p6", "port", ("h", 2, 3))
    m.station("p7", "port", ("h", 4, 3))
    m.station("c1", "charger", ("v", 0, 2))
    m.notes = ["The bottom corridor is cut by a rack block between aisles 2 and 3:",
               "trips between its two halves cross on the wet aisle (short) or on",
               "cross-aisle 2 or the top corridor (longer, smooth)."]
    return m.build()


def map2():
    m = Layout(
        "map2",
        "medium labyrinth floor, 24 m x 15 m, 10 ports, two chargers, "
        "two one-way aisles",
        xs=[0.0, 3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 21.0, 24.0],
        ys=[0.0, 3.0, 6.0, 9.0, 12.0, 15.0],
        hmask=["----#---",
               "-#--#-#-",
               "---#--#-",
               "-#-----#",
               "--#-#---",
               "--------"],
        vmask=["|||||", "|#|#|", "||||#", "#|^||", "|||||",
               "||#||", "|v|||", "#||||", "|||||"],
    )
    for c in [0, 2, 5, 7]:
        m.station(f"p{len(m.stations) + 1}", "port", ("h", c, 0))
    for c in [0, 3, 5, 7]:
        m.station(f"p{len(m.stations) + 1}", "port", ("h", c, 5))
    m.station("p9", "port", ("v", 0, 2))
    m.station("p10", "port", ("v", 8, 2))
    m.station("c1", "charger", ("h", 2, 2))
    m.station("c2", "charger", ("h", 5, 4))
    m.notes = ["Aisle 3 is one-way north between cross-aisles 2 and 3, aisle 6",
               "one-way south between cross-aisles 1 and 2."]
    return m.build()


def map3():
    xs = [round(3.5 * i, 3) for i in range(15)]
    ys = [round(3.5 * j, 3) for j in range(8)]
    m = Layout(
        "map3",
        "large warehouse, 49 m x 24.5 m, 16 ports in four regions "
        "(receiving, storage_west, storage_east, shipping), two chargers",
        xs=xs,
        ys=ys,
        hmask=["------#-------",
               "-#-#-#--#-#-#-",
               "--#-#---#-#-#-",
               "-#--#-#--#--#-",
               "-#---#--#-#---",
               "--#-#--#--#-#-",
               "-#-#--#---#-#-",
               "-------#------"],
        vmask=["|||||||", "||#||||", "|||#|||", "#||||#|", "||#||||",
               "|||||#|", "||||#||", "|||#|||", "#||||||", "||||#||",
               "|#|||||", "|||||#|", "||#||||", "|||#|||", "|||||||"],
    )
    for c in [0, 3, 8, 11]:
        m.station(f"p{len(m.stations) + 1}", "port", ("h", c, 0))
    for c in [1, 4, 9, 12]:
        m.station(f"p{len(m.stations) + 1}", "port", ("h", c, 7))
    for r in [1, 5]:
        m.station(f"p{len(m.stations) + 1}", "port", ("v", 0, r))
    for r in [1, 5]:
        m.station(f"p{len(m.stations) + 1}", "port", ("v", 14, r))
    m.station("p13", "port", ("v", 4, 1))
    m.station("p14", "port", ("v", 11, 1))
    m.station("p15", "port", ("v", 4, 5))
    m.station("p16", "port", ("v", 10, 5))
    m.station("c1", "charger", ("h", 5, 0))
    m.station("c2", "charger", ("h", 6, 7))

    def region(x, y):
        west, south = x < 24.5, y < 12.25
        return {(True, True): "receiving", (True, False): "storage_west",
                (False, False): "storage_east", (False, True): "shipping"}[(west, south)]

    m.region = region
    m.notes = ["Regions: receiving (south-west), storage_west (north-west),",
               "storage_east (north-east), shipping (south-east)."]
    return m.build()


if __name__ == "__main__":
    for m in [map1(), map2(), map3()]:
        m.report()
        with open(f"{m.name}.toml", "w") as f:
            f.write(m.toml())
