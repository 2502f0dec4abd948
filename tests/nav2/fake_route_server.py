#!/usr/bin/env python3
"""Fake Nav2 Route Server (route_server + route tracker + a scripted robot) on zenoh.

A test stand-in for knowmesh's `knowmesh nav2` agent, written from the ROS 2 /
Nav2 / rmw_zenoh / zenoh-plugin-ros2dds sources (see WIRE.md for every fact and
its source) with the PyPI packages `eclipse-zenoh` and `rosbags`, independently
of knowmesh's code.  The control interface (stdin commands, stdout events) is
specified in CONTROL.md beside this file.  Logs go to stderr.
"""

import argparse
import copy
import json
import math
import os
import queue
import re
import signal
import struct
import sys
import threading
import time
import traceback
import uuid

import numpy as np
import xxhash
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype

F32 = np.float32
F32_MAX = F32(np.finfo(np.float32).max)


def log(*args):
    print("[fake_route_server]", *args, file=sys.stderr, flush=True)


_out_lock = threading.Lock()


def emit(obj):
    line = json.dumps(obj, separators=(",", ":"))
    with _out_lock:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def now_ns():
    return time.time_ns()


# ---------------------------------------------------------------------------
# Interface definitions (field lists of the real .msg/.srv/.action files,
# ros-navigation/navigation2 nav2_msgs/, ros2/rcl_interfaces action_msgs/)
# ---------------------------------------------------------------------------

NAV2_MSGS = {
    "nav2_msgs/msg/EdgeCost": "uint16 edgeid\nfloat32 cost\n",
    "nav2_msgs/msg/RouteNode": "uint16 nodeid\ngeometry_msgs/Point position\n",
    "nav2_msgs/msg/RouteEdge": "uint16 edgeid\ngeometry_msgs/Point start\ngeometry_msgs/Point end\n",
    "nav2_msgs/msg/Route": ("std_msgs/Header header\nfloat32 route_cost\n"
                            "nav2_msgs/RouteNode[] nodes\nnav2_msgs/RouteEdge[] edges\n"),
}
DYN_REQ = "uint16[] closed_edges\nuint16[] opened_edges\nnav2_msgs/EdgeCost[] adjust_edges\n"
DYN_REP = "bool success\n"
CATR_GOAL = ("uint16 start_id\ngeometry_msgs/PoseStamped start\nuint16 goal_id\n"
             "geometry_msgs/PoseStamped goal\nbool use_start\nbool use_poses\n")
CATR_RESULT = "builtin_interfaces/Duration execution_duration\nuint16 error_code\nstring error_msg\n"
CATR_FEEDBACK = ("uint16 last_node_id\nuint16 next_node_id\nuint16 current_edge_id\n"
                 "nav2_msgs/Route route\nnav_msgs/Path path\nstring[] operations_triggered\n"
                 "bool rerouted\n")
CANCEL_REQ = "action_msgs/GoalInfo goal_info\n"
CANCEL_REP = "int8 return_code\naction_msgs/GoalInfo[] goals_canceling\n"

DYN_SRV = "nav2_msgs/srv/DynamicEdges"
ODOM_T = "nav_msgs/msg/Odometry"   # in rosbags' typestore (nav_msgs), as ROS 2 ships it
CATR = "nav2_msgs/action/ComputeAndTrackRoute"
STATUS_T = "action_msgs/msg/GoalStatusArray"
CANCEL_SRV = "action_msgs/srv/CancelGoal"


def _fixname(n):
    return re.sub(r"^([^/]+)/(srv|action)/msg/", r"\1/\2/", n)


def _fixdesc(d):
    if d[0] == Nodetype.NAME:
        return (d[0], _fixname(d[1]))
    if d[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return (d[0], (_fixdesc(d[1][0]), d[1][1]))
    return d


class Types:
    """CDR (rosbags) and RIHS01 type hashes (rosbags' REP-2011 implementation).

    rosbags normalises every type name to pkg/msg/Name, so for CDR the service
    and action parts are registered as pkg/msg/<Name>_Request etc. (CDR does not
    depend on names); for hashing, a second store gets the exact rosidl names
    (pkg/srv/..., pkg/action/...) by editing its field table directly.
    """

    def __init__(self):
        self.ser = get_typestore(Stores.ROS2_KILTED)
        self.ser.fielddefs = copy.deepcopy(self.ser.fielddefs)
        self.ser.types = dict(self.ser.types)
        defs = {}
        for n, t in NAV2_MSGS.items():
            defs.update(get_types_from_msg(t, n))
        for n, t in [
            ("nav2_msgs/msg/DynamicEdges_Request", DYN_REQ),
            ("nav2_msgs/msg/DynamicEdges_Response", DYN_REP),
            ("nav2_msgs/msg/ComputeAndTrackRoute_Goal", CATR_GOAL),
            ("nav2_msgs/msg/ComputeAndTrackRoute_Result", CATR_RESULT),
            ("nav2_msgs/msg/ComputeAndTrackRoute_Feedback", CATR_FEEDBACK),
            ("nav2_msgs/msg/ComputeAndTrackRoute_FeedbackMessage",
             "unique_identifier_msgs/UUID goal_id\nnav2_msgs/ComputeAndTrackRoute_Feedback feedback\n"),
            ("nav2_msgs/msg/ComputeAndTrackRoute_SendGoal_Request",
             "unique_identifier_msgs/UUID goal_id\nnav2_msgs/ComputeAndTrackRoute_Goal goal\n"),
            ("nav2_msgs/msg/ComputeAndTrackRoute_SendGoal_Response",
             "bool accepted\nbuiltin_interfaces/Time stamp\n"),
            ("nav2_msgs/msg/ComputeAndTrackRoute_GetResult_Request",
             "unique_identifier_msgs/UUID goal_id\n"),
            ("nav2_msgs/msg/ComputeAndTrackRoute_GetResult_Response",
             "int8 status\nnav2_msgs/ComputeAndTrackRoute_Result result\n"),
            ("action_msgs/msg/CancelGoal_Request", CANCEL_REQ),
            ("action_msgs/msg/CancelGoal_Response", CANCEL_REP),
        ]:
            defs.update(get_types_from_msg(t, n))
        self.ser.register(defs)
        self.hashes = self._compute_hashes()

    def T(self, name):
        return self.ser.types[name]

    def cdr(self, msg, name):
        return bytes(self.ser.serialize_cdr(msg, name))

    def decode(self, data, name):
        return self.ser.deserialize_cdr(bytes(data), name)

    @staticmethod
    def _compute_hashes():
        ts = get_typestore(Stores.ROS2_KILTED)
        ts.fielddefs = copy.deepcopy(ts.fielddefs)
        # rosidl maps the .msg type `char` to IDL uint8 (type id 3) before
        # hashing; rosbags keeps it as char (13).  Only service_msgs/
        # ServiceEventInfo.client_gid (char[16]) is affected here.
        c, f = ts.fielddefs["service_msgs/msg/ServiceEventInfo"]
        f = [(n, (Nodetype.ARRAY, ((Nodetype.BASE, ("uint8", 0)), 16))) if n == "client_gid" else (n, d)
             for n, d in f]
        ts.fielddefs["service_msgs/msg/ServiceEventInfo"] = (c, f)

        def reg(name, text):
            (c2, f2), = get_types_from_msg(text, "tmp/msg/T").values()
            ts.fielddefs[name] = (c2, [(n, _fixdesc(x)) for n, x in f2])

        def srv(name, req, rep):
            reg(name + "_Request", req)
            reg(name + "_Response", rep)
            reg(name + "_Event", f"service_msgs/ServiceEventInfo info\n{name}_Request[<=1] request\n"
                                 f"{name}_Response[<=1] response\n")
            reg(name, f"{name}_Request request_message\n{name}_Response response_message\n"
                      f"{name}_Event event_message\n")
            return ts.hash_rihs01(name)

        for n, t in NAV2_MSGS.items():
            reg(n, t)
        h = {}
        h[DYN_SRV] = srv(DYN_SRV, DYN_REQ, DYN_REP)
        reg(CATR + "_Goal", CATR_GOAL)
        reg(CATR + "_Result", CATR_RESULT)
        reg(CATR + "_Feedback", CATR_FEEDBACK)
        h[CATR + "_SendGoal"] = srv(CATR + "_SendGoal", f"unique_identifier_msgs/UUID goal_id\n{CATR}_Goal goal\n",
                                    "bool accepted\nbuiltin_interfaces/Time stamp\n")
        h[CATR + "_GetResult"] = srv(CATR + "_GetResult", "unique_identifier_msgs/UUID goal_id\n",
                                     f"int8 status\n{CATR}_Result result\n")
        reg(CATR + "_FeedbackMessage", f"unique_identifier_msgs/UUID goal_id\n{CATR}_Feedback feedback\n")
        h[CATR + "_FeedbackMessage"] = ts.hash_rihs01(CATR + "_FeedbackMessage")
        h[CANCEL_SRV] = srv(CANCEL_SRV, CANCEL_REQ, CANCEL_REP)
        h[STATUS_T] = ts.hash_rihs01(STATUS_T)
        h[ODOM_T] = ts.hash_rihs01(ODOM_T)
        return h


def dds_type(ros_type):
    """pkg/msg/Name -> pkg::msg::dds_::Name_ (rmw_zenoh / rosidl_typesupport_fastrtps naming)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


# ---------------------------------------------------------------------------
# rmw_zenoh attachment (zenoh-ext serialization of int64, int64, uint8[16])
# ---------------------------------------------------------------------------

def make_attachment(seq, ts_ns, gid):
    assert len(gid) == 16
    return struct.pack("<qq", seq, ts_ns) + bytes([16]) + bytes(gid)


def _leb128(buf, pos):
    val = 0
    shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise ValueError("truncated sequence length")
        b = buf[pos]
        pos += 1
        val |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return val, pos


def parse_attachment(raw):
    """Decode like rmw_zenoh's AttachmentData(const zenoh::Bytes &) with zenoh-cpp's
    ext::Deserializer: int64 LE, int64 LE, then a std::array<uint8_t,16>, which is a
    LEB128 sequence length that must be 16 followed by 16 bytes.  Trailing bytes
    are not checked by rmw_zenoh (no is_done() call).  Raises ValueError."""
    if len(raw) < 16:
        raise ValueError(f"attachment too short ({len(raw)} bytes)")
    seq, ts_ns = struct.unpack_from("<qq", raw, 0)
    n, pos = _leb128(raw, 16)
    if n != 16:
        raise ValueError(f"gid sequence length {n} != 16")
    if len(raw) < pos + 16:
        raise ValueError("attachment gid truncated")
    return seq, ts_ns, bytes(raw[pos:pos + 16])


def entity_gid(liveliness_key):
    """rmw_zenoh Entity: XXH3-128 of the liveliness key, low64 then high64 (little-endian host)."""
    h = xxhash.xxh3_128_intdigest(liveliness_key.encode())
    return struct.pack("<QQ", h & 0xFFFFFFFFFFFFFFFF, h >> 64)


# rmw_zenoh liveliness QoS strings (qos_to_keyexpr, relative to rmw_zenoh defaults:
# RELIABLE, VOLATILE, KEEP_LAST, depth 42, infinite deadline/lifespan/lease, AUTOMATIC)
QOS_DEFAULT_10 = "::,10:,:,:,,"      # rmw_qos_profile_default / services_default (KEEP_LAST 10)
QOS_STATUS = ":1:,1:,:,:,,"          # rcl_action status: TRANSIENT_LOCAL(1), KEEP_LAST(1) depth 1


# ---------------------------------------------------------------------------
# Graph (GeoJsonGraphFileLoader) and route planning (RoutePlanner, EdgeScorer)
# ---------------------------------------------------------------------------

class Edge:
    __slots__ = ("id", "start", "end", "cost", "overridable", "metadata", "operations", "key")

    def __init__(self, eid, start, end, cost, overridable, metadata, operations, key):
        self.id = eid
        self.start = start
        self.end = end
        self.cost = cost
        self.overridable = overridable
        self.metadata = metadata
        self.operations = operations
        self.key = key


class Node:
    __slots__ = ("idx", "id", "x", "y", "neighbors", "metadata", "operations",
                 "integrated_cost", "traversal_cost", "parent_edge")

    def __init__(self, idx, nid, x, y, metadata, operations):
        self.idx = idx
        self.id = nid
        self.x = F32(x)
        self.y = F32(y)
        self.neighbors = []
        self.metadata = metadata
        self.operations = operations
        self.reset()

    def reset(self):
        self.integrated_cost = F32_MAX
        self.traversal_cost = F32_MAX
        self.parent_edge = None


class Graph:
    def __init__(self, path):
        with open(path) as f:
            data = json.load(f)
        feats = data["features"]
        nodes = [ft for ft in feats if ft["geometry"]["type"] == "Point"]
        edges = [ft for ft in feats if ft["geometry"]["type"] in ("MultiLineString", "LineString")]
        if not nodes or not edges:
            raise ValueError("graph has no nodes or no edges")
        self.nodes = []
        self.id_to_idx = {}
        for i, ft in enumerate(nodes):
            p = ft["properties"]
            c = ft["geometry"]["coordinates"]
            n = Node(i, int(p["id"]), c[0], c[1], p.get("metadata", {}) or {}, p.get("operations", []) or [])
            self.nodes.append(n)
            self.id_to_idx[n.id] = i
        self.edges = []
        for k, ft in enumerate(edges):
            p = ft["properties"]
            s, e = int(p["startid"]), int(p["endid"])
            if s not in self.id_to_idx or e not in self.id_to_idx:
                raise ValueError(f"edge {p['id']}: start or end id does not exist")
            sn = self.nodes[self.id_to_idx[s]]
            en = self.nodes[self.id_to_idx[e]]
            ed = Edge(int(p["id"]), sn, en, F32(p.get("cost", 0.0)), bool(p.get("overridable", True)),
                      p.get("metadata", {}) or {}, p.get("operations", []) or [], k)
            sn.neighbors.append(ed)
            self.edges.append(ed)

    def node(self, nid):
        return self.nodes[self.id_to_idx[nid]]

    @staticmethod
    def length(e):
        return float(np.hypot(F32(e.end.x - e.start.x), F32(e.end.y - e.start.y)))


class NoValidRoute(Exception):
    code = 405


class NoValidGraph(Exception):
    code = 402


class StdHeap:
    """std::priority_queue<pair<float,Node*>, vector, NodeComparator{a.first > b.first}>
    with libstdc++'s push_heap/pop_heap, so that ties pop in the same order as Nav2's."""

    def __init__(self):
        self.c = []

    @staticmethod
    def comp(a, b):
        return a[0] > b[0]

    def _push_heap(self, hole, top, value):
        c = self.c
        parent = (hole - 1) // 2
        while hole > top and self.comp(c[parent], value):
            c[hole] = c[parent]
            hole = parent
            parent = (hole - 1) // 2
        c[hole] = value

    def push(self, item):
        self.c.append(item)
        self._push_heap(len(self.c) - 1, 0, item)

    def pop(self):
        c = self.c
        top = c[0]
        n = len(c)
        if n > 1:
            value = c[n - 1]
            c[n - 1] = c[0]
            length = n - 1
            hole = 0
            second = 0
            while second < (length - 1) // 2:
                second = 2 * (second + 1)
                if self.comp(c[second], c[second - 1]):
                    second -= 1
                c[hole] = c[second]
                hole = second
            if (length & 1) == 0 and second == (length - 2) // 2:
                second = 2 * (second + 1)
                c[hole] = c[second - 1]
                hole = second - 1
            self._push_heap(hole, 0, value)
        c.pop()
        return top

    def __bool__(self):
        return bool(self.c)


class Scorers:
    """EdgeScorer with [DistanceScorer(weight), DynamicEdgesScorer(name)] (edge_scorer.cpp,
    distance_scorer.cpp, dynamic_edges_scorer.cpp)."""

    def __init__(self, distance_weight):
        self.weight = F32(distance_weight)
        self.penalties = {}   # edge id -> float32 (dynamic_penalties_, never erased)
        self.closed = set()   # closed_edges_

    def clear(self):
        self.penalties = {}
        self.closed = set()

    def adjust(self, closed, opened, adjust):
        for e in closed:
            self.closed.add(int(e))
        for e in opened:
            self.closed.discard(int(e))
        for eid, cost in adjust:
            self.penalties[int(eid)] = F32(cost)

    def score(self, edge):
        total = F32(0.0)
        # DistanceScorer
        speed = edge.metadata.get("speed_limit", 1.0)
        try:
            speed = F32(speed)
        except Exception:
            speed = F32(1.0)
        d = np.hypot(F32(edge.end.x - edge.start.x), F32(edge.end.y - edge.start.y))
        total = F32(total + F32(self.weight * d / speed))
        # DynamicEdgesScorer
        if edge.id in self.closed:
            return None
        total = F32(total + self.penalties.get(edge.id, F32(0.0)))
        return total


class Route:
    def __init__(self, start, edges, cost, edge_costs):
        self.start = start
        self.edges = edges
        self.cost = F32(cost)
        self.edge_costs = edge_costs


def find_route(graph, scorers, start, goal, blocked_ids=()):
    """RoutePlanner::findRoute (Dijkstra) plus RouteServer::findRoute's start==goal case."""
    if start is goal:
        return Route(start, [], F32(0.0), [])
    for n in graph.nodes:
        n.reset()
    start.integrated_cost = F32(0.0)
    q = StdHeap()
    q.push((F32(0.0), start))
    while q:
        cost, node = q.pop()
        if cost != node.integrated_cost:
            continue
        if node is goal:
            break
        for edge in node.neighbors:
            nb = edge.end
            if any(b == edge.id or b == nb.id for b in blocked_ids):
                continue
            if not edge.overridable:
                if edge.cost <= 0.0:
                    raise NoValidGraph(f"Edge {edge.id} doesn't contain and cannot compute a valid edge cost!")
                tc = edge.cost
            else:
                tc = scorers.score(edge)
                if tc is None:
                    continue
            pc = F32(cost + tc)
            if pc < nb.integrated_cost:
                nb.parent_edge = edge
                nb.integrated_cost = pc
                nb.traversal_cost = tc
                q.push((pc, nb))
    if goal.parent_edge is None:
        raise NoValidRoute("Could not find a route to the requested goal!")
    edges = []
    e = goal.parent_edge
    while e is not None:
        edges.append(e)
        e = e.start.parent_edge
    edges.reverse()
    return Route(start, edges, goal.integrated_cost, [float(x.end.traversal_cost) for x in edges])


def normalized_dot(v1x, v1y, v2x, v2y):
    m1 = math.hypot(v1x, v1y)
    m2 = math.hypot(v2x, v2y)
    if m1 < 1e-6 or m2 < 1e-6:
        return 0.0
    return (v1x / m1) * (v2x / m2) + (v1y / m1) * (v2y / m2)


def closest_point(px, py, sx, sy, ex, ey):
    vx, vy = ex - sx, ey - sy
    ux, uy = sx - px, sy - py
    uv = vx * ux + vy * uy
    vv = vx * vx + vy * vy
    if vv < 1e-6:
        return sx, sy
    t = -uv / vv
    if 0.0 < t < 1.0:
        return (1.0 - t) * sx + t * ex, (1.0 - t) * sy + t * ey
    if t <= 0.0:
        return sx, sy
    return ex, ey


# ---------------------------------------------------------------------------
# Wires
# ---------------------------------------------------------------------------

class Endpoint:
    """A declared ROS entity: zenoh key, liveliness key, gid, publication sequence."""

    def __init__(self, key, token_key, gid=None):
        self.key = key
        self.token_key = token_key
        self.gid = gid
        self.seq = 1
        self.obj = None
        self.token = None


class RmwZenohWire:
    name = "rmw-zenoh"

    def __init__(self, fake):
        self.f = fake
        self.next_entity = 1

    def new_id(self):
        i = self.next_entity
        self.next_entity += 1
        return i

    def _token(self, kind, eid, topic=None, typ=None, hsh=None, qos=None):
        f = self.f
        parts = ["@ros2_lv", str(f.domain), str(f.session.zid()), "0", str(eid), kind, "%",
                 mangle(f.ns or "/"), "route_server"]
        if topic is not None:
            parts += [mangle(topic), mangle(typ), mangle(hsh), qos]
        return "/".join(parts)

    def key(self, name, typ, hsh):
        return f"{self.f.domain}/{name.lstrip('/')}/{typ}/{hsh}"

    def node_endpoint(self):
        return Endpoint(None, self._token("NN", 0))

    def service_endpoint(self, name, srv_type, hsh):
        t = dds_type(srv_type)
        tok = self._token("SS", self.new_id(), name, t, hsh, QOS_DEFAULT_10)
        return Endpoint(self.key(name, t, hsh), tok, entity_gid(tok))

    def publisher_endpoint(self, name, msg_type, hsh, qos):
        t = dds_type(msg_type)
        tok = self._token("MP", self.new_id(), name, t, hsh, qos)
        return Endpoint(self.key(name, t, hsh), tok, entity_gid(tok))

    def action_token(self, name, typ):
        return None

    def plugin_token(self):
        return None

    def declare_status_publisher(self, ep):
        # rmw_publisher_data.cpp: TRANSIENT_LOCAL -> AdvancedPublisher with cache(depth),
        # publisher_detection, and (RELIABLE) sample miss detection with a 500 ms sporadic heartbeat.
        return zenoh.ext.declare_advanced_publisher(
            self.f.session, ep.key,
            cache=zenoh.ext.CacheConfig(1),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
            publisher_detection=True,
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.DROP)

    def declare_volatile_publisher(self, ep):
        return zenoh.ext.declare_advanced_publisher(
            self.f.session, ep.key, reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.DROP)

    def put(self, ep, payload, stamp_ns=None):
        att = make_attachment(ep.seq, now_ns() if stamp_ns is None else stamp_ns, ep.gid)
        ep.seq += 1
        ep.obj.put(payload, attachment=att)

    def lose(self, ep):
        # rmw_zenoh numbers a message before zenoh takes it: a dropped one leaves a gap.
        ep.seq += 1

    def check_request(self, query):
        """rmw_zenoh ServiceData::take_request: payload, then attachment, seq >= 0, ts >= 0.
        Returns (meta, None) or (None, reason)."""
        att = query.attachment
        if att is None:
            return None, "no attachment (rmw_zenoh: 'ServiceData take_request attachment is empty')"
        raw = att.to_bytes()
        if len(raw) == 0:
            return None, "empty attachment"
        try:
            seq, ts_ns, gid = parse_attachment(raw)
        except ValueError as e:
            return None, f"malformed attachment: {e}"
        if seq < 0:
            return None, "attachment sequence_number < 0"
        if ts_ns < 0:
            return None, "attachment source_timestamp < 0"
        return {"seq": seq, "ts": ts_ns, "gid": gid, "sender": gid.hex()}, None

    def reply(self, query, ep, payload, meta):
        att = make_attachment(meta["seq"], now_ns(), meta["gid"])
        query.reply(ep.key, payload, attachment=att)


class Ros2ddsWire:
    """What zenoh-bridge-ros2dds puts on zenoh for a DDS route_server (route_service_srv.rs,
    route_action_srv.rs, route_publisher.rs, liveliness_mgt.rs, ros2_utils.rs)."""
    name = "ros2dds"

    def __init__(self, fake):
        self.f = fake

    def key(self, name):
        ns = self.f.bridge_ns
        k = name.lstrip("/")
        return f"{ns}/{k}" if ns else k

    @staticmethod
    def esc(s):
        return s.replace("/", "\u00a7")

    def node_endpoint(self):
        return None

    def plugin_token(self):
        return f"@/{self.f.session.zid()}/@ros2_lv"

    def service_endpoint(self, name, srv_type, hsh, token=True):
        k = self.key(name)
        tok = f"@/{self.f.session.zid()}/@ros2_lv/SS/{self.esc(k)}/{self.esc(srv_type)}" if token else None
        return Endpoint(k, tok)

    def publisher_endpoint(self, name, msg_type, hsh, qos):
        # action feedback/status routes declare no token of their own (is_message_for_action)
        return Endpoint(self.key(name), None)

    def action_token(self, name, typ):
        return f"@/{self.f.session.zid()}/@ros2_lv/AS/{self.esc(self.key(name))}/{self.esc(typ)}"

    def declare_status_publisher(self, ep):
        # route_publisher.rs: TRANSIENT_LOCAL reader QoS (KEEP_LAST 1) -> cache of
        # depth * transient_local_cache_multiplier (10), publisher_detection, RELIABLE,
        # Locality::Remote, CongestionControl::Block (reliable_routes_blocking=true).
        return zenoh.ext.declare_advanced_publisher(
            self.f.session, ep.key, cache=zenoh.ext.CacheConfig(10), publisher_detection=True,
            reliability=zenoh.Reliability.RELIABLE, allowed_destination=zenoh.Locality.REMOTE,
            congestion_control=zenoh.CongestionControl.BLOCK)

    def declare_volatile_publisher(self, ep):
        return zenoh.ext.declare_advanced_publisher(
            self.f.session, ep.key, reliability=zenoh.Reliability.RELIABLE,
            allowed_destination=zenoh.Locality.REMOTE, congestion_control=zenoh.CongestionControl.BLOCK)

    def put(self, ep, payload, stamp_ns=None):
        ep.obj.put(payload)

    def lose(self, ep):
        pass  # the bridge numbers nothing: a lost message leaves no trace

    def check_request(self, query):
        # route_zenoh_request_to_dds: payload < 4 bytes or representation byte > 1 -> dropped.
        p = query.payload
        if p is not None:
            b = p.to_bytes()
            if len(b) < 4 or b[1] > 1:
                return None, "invalid CDR request (bridge drops it)"
        sender = ""
        att = query.attachment
        if att is not None:
            raw = att.to_bytes()
            if raw[:3] == b"rqh" and len(raw) == 20:
                sender = raw[3:11].hex()
        return {"sender": sender}, None

    def reply(self, query, ep, payload, meta):
        query.reply(ep.key, payload)


def mangle(s):
    return s.replace("/", "%")


# ---------------------------------------------------------------------------
# The fake
# ---------------------------------------------------------------------------

ACCEPTED, EXECUTING, CANCELING, SUCCEEDED, CANCELED, ABORTED = 1, 2, 3, 4, 5, 6
# A wheel odometry's covariance: small variances on the diagonal (x, y, z, roll, pitch, yaw).
ODOM_COVARIANCE = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]).astype(np.float64).reshape(36)
STATUS_NAME = {SUCCEEDED: "succeeded", CANCELED: "canceled", ABORTED: "aborted"}
RESULT_TIMEOUT_S = 900.0  # rcl_action_server_get_default_options(): result_timeout 15 min

QUERY_OPS = {"ReroutingService", "CollisionMonitor"}            # RouteOperationType::ON_QUERY
STATUS_OPS = {"AdjustSpeedLimit", "TimeMarker"}                  # RouteOperationType::ON_STATUS_CHANGE


class Goal:
    def __init__(self, uid, goal_node, start_node, source):
        self.uuid = uid
        self.goal_node = goal_node
        self.start_node = start_node
        self.source = source
        self.stamp_ns = now_ns()
        self.status = EXECUTING
        self.terminal_ns = None
        self.result_waiters = []
        self.error_code = 0
        self.error_msg = ""
        self.start_wall = time.time()
        # tracking state (RouteTrackingState)
        self.route = None
        self.last = None
        self.next = None
        self.cur = None
        self.idx = -1
        self.within = False
        # ReroutingState
        self.first_time = True
        self.rr_start_id = None
        self.rr_pose = None
        self.rr_curr_edge = None
        self.rr_closest = None
        self.route_msg = None
        self.path_msg = None
        self.pending_ops = []
        self.reroute_req = False
        self.cancel_req = False

    @property
    def hex(self):
        return self.uuid.hex()


class Seg:
    __slots__ = ("x0", "y0", "x1", "y1", "length", "edge", "full", "done")

    def __init__(self, x0, y0, x1, y1, edge, full):
        self.x0, self.y0, self.x1, self.y1 = x0, y0, x1, y1
        self.length = math.hypot(x1 - x0, y1 - y0)
        self.edge = edge
        self.full = full
        self.done = 0.0


class Fake:
    def __init__(self, a):
        self.a = a
        self.types = Types()
        self.graph = Graph(a.graph)
        self.scorers = Scorers(a.distance_weight)
        ns = a.namespace.strip()
        ns = "" if ns in ("", "/") else "/" + ns.strip("/")
        self.ns = ns
        self.domain = a.domain
        self.bridge_ns = a.bridge_namespace.strip().strip("/")
        self.speed = a.speed
        self.time_scale = a.time_scale
        self.factors = {}
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self.cmdq = queue.Queue()
        self.stop = threading.Event()
        self.requests = 0
        self.rejected = 0
        self.tokens = set()
        self.goals = []          # known goals (GoalStatusArray), acceptance order
        self.goal = None         # active goal
        self.server_up = False
        self.action_up = False
        self.restart_at = None
        self.restart_mode = "lifecycle"
        self.ops_cfg = [o for o in (a.operations.split(",") if a.operations else []) if o]
        self.last_query_fb = 0.0
        # robot
        if a.start_node is not None:
            n0 = self.graph.node(a.start_node)
        else:
            n0 = self.graph.nodes[0]
        self.rx, self.ry = float(n0.x), float(n0.y)
        self.at_node = n0            # node the robot stands on when idle (None when mid-edge)
        self.stop_edge = None        # edge the robot stopped on (mid-edge), if any
        self.segs = []
        self.trav = None             # (edge, t0_s, t0_wall)
        self.trav_held = 0.0         # scripted seconds held on the edge being traversed
        self.hold_start = 0.0        # scripted time the last hold began
        self.hold_end = 0.0          # ... and ends (the robot stands still before it)
        self.hold_armed = None       # (edge id, s, after_m): a hold waiting for the robot to get there
        self.heading = 0.0           # yaw of the last segment driven
        self.odom_rate = a.odom_rate
        self.next_odom_t = None      # scripted time of the next odometry sample
        self.t_s = 0.0               # scripted clock
        self.t_wall = time.time()
        self.session = None
        self.hash_dyn = a.type_hash_override or self.types.hashes[DYN_SRV]
        self.wire = None
        self.ep = {}
        self.node_token = None
        self.plugin_tok = None
        self.liv_subs = []

    # ------------------------------------------------------------------ session
    def open_session(self):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps(self.a.connect or []))
        conf.insert_json5("listen/endpoints", json.dumps(self.a.listen or ["tcp/127.0.0.1:0"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("timestamping/enabled", "true")
        conf.insert_json5("queries_default_timeout", "60000")
        self.session = zenoh.open(conf)
        log(f"session {self.session.zid()} wire={self.a.wire}")
        self.wire = RmwZenohWire(self) if self.a.wire == "rmw-zenoh" else Ros2ddsWire(self)
        lv = self.session.liveliness()
        for k in ("@ros2_lv/**", "@/*/@ros2_lv/**", "@/*/@ros2_lv"):
            self.liv_subs.append(lv.declare_subscriber(k, self._on_token, history=True))

    def _on_token(self, sample):
        k = str(sample.key_expr)
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.tokens.discard(k)
            else:
                self.tokens.add(k)

    def close_session(self):
        for s in self.liv_subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.liv_subs = []
        try:
            self.session.close()
        except Exception:
            pass
        self.session = None

    # ------------------------------------------------------------------ declarations
    def name(self, rel):
        return f"{self.ns}/{rel}"

    def declare_node(self):
        w = self.wire
        ep = w.node_endpoint()
        if ep is not None:
            self.node_token = self.session.liveliness().declare_token(ep.token_key)
            self.ep["node"] = ep
        pt = w.plugin_token()
        if pt:
            self.plugin_tok = self.session.liveliness().declare_token(pt)

    def undeclare_node(self):
        for t in (self.node_token, self.plugin_tok):
            if t is not None:
                t.undeclare()
        self.node_token = self.plugin_tok = None

    def declare_server(self):
        """DynamicEdgesScorer service: queryable first, then its token (rmw_service_data.cpp)."""
        name = self.name(f"route_server/{self.a.scorer}/adjust_edges")
        ep = self.wire.service_endpoint(name, DYN_SRV, self.hash_dyn)
        # rmw_zenoh declares its service queryables complete (rmw_service_data.cpp);
        # zenoh-plugin-ros2dds does not (route_service_srv.rs declare_queryable).
        complete = not isinstance(self.wire, Ros2ddsWire)
        ep.obj = self.session.declare_queryable(ep.key, self._on_adjust, complete=complete)
        if ep.token_key:
            ep.token = self.session.liveliness().declare_token(ep.token_key)
        self.ep["adjust"] = ep
        self.server_up = True
        log(f"adjust_edges on {ep.key}")

    def undeclare_server(self):
        ep = self.ep.pop("adjust", None)
        if ep:
            if ep.token:
                ep.token.undeclare()
            ep.obj.undeclare()
        self.server_up = False

    def declare_action(self):
        w = self.wire
        h = self.types.hashes
        base = self.name("compute_and_track_route")
        fb = w.publisher_endpoint(base + "/_action/feedback", CATR + "_FeedbackMessage",
                                  h[CATR + "_FeedbackMessage"], QOS_DEFAULT_10)
        st = w.publisher_endpoint(base + "/_action/status", STATUS_T, h[STATUS_T], QOS_STATUS)
        fb.obj = w.declare_volatile_publisher(fb)
        st.obj = w.declare_status_publisher(st)
        for ep in (fb, st):
            if ep.token_key:
                ep.token = self.session.liveliness().declare_token(ep.token_key)
        self.ep["feedback"], self.ep["status"] = fb, st
        log(f"feedback on {fb.key}; status on {st.key}")
        for sub, typ, cb in (("send_goal", CATR + "_SendGoal", self._on_send_goal),
                             ("cancel_goal", CANCEL_SRV, self._on_cancel_goal),
                             ("get_result", CATR + "_GetResult", self._on_get_result)):
            nm = base + "/_action/" + sub
            if isinstance(w, Ros2ddsWire):
                ep = w.service_endpoint(nm, typ, h[typ], token=False)
            else:
                ep = w.service_endpoint(nm, typ, h[typ])
            ep.obj = self.session.declare_queryable(ep.key, cb, complete=not isinstance(w, Ros2ddsWire))
            if ep.token_key:
                ep.token = self.session.liveliness().declare_token(ep.token_key)
            self.ep[sub] = ep
        at = w.action_token(base, CATR)
        self.action_tok = self.session.liveliness().declare_token(at) if at else None
        self.action_up = True
        self.publish_status()

    def undeclare_action(self):
        if getattr(self, "action_tok", None) is not None:
            self.action_tok.undeclare()
            self.action_tok = None
        for k in ("feedback", "status", "send_goal", "cancel_goal", "get_result"):
            ep = self.ep.pop(k, None)
            if ep:
                if ep.token:
                    ep.token.undeclare()
                ep.obj.undeclare()
        self.action_up = False

    def declare_odom(self):
        """The robot's odometry publisher: nav_msgs/Odometry on <ns>/odom (Nav2's odom_topic
        default), keep last 10, reliable, volatile, as a robot base's controller publishes it."""
        if self.odom_rate <= 0:
            return
        w = self.wire
        ep = w.publisher_endpoint(self.name("odom"), ODOM_T, self.types.hashes[ODOM_T], QOS_DEFAULT_10)
        ep.obj = w.declare_volatile_publisher(ep)
        if ep.token_key:
            ep.token = self.session.liveliness().declare_token(ep.token_key)
        self.ep["odom"] = ep
        log(f"odometry on {ep.key} at {self.odom_rate} scripted Hz")

    def bring_up(self):
        with self.lock:
            self.declare_node()
            self.declare_action()
            self.declare_server()
            self.declare_odom()      # last: the route server's entity ids stay as they were
        emit({"event": "ready", "wire": self.wire.name, "zid": str(self.session.zid()),
              "service_key": self.ep["adjust"].key, "type_hash": self.hash_dyn})

    # ------------------------------------------------------------------ adjust_edges
    def _on_adjust(self, query):
        with query:
            try:
                self._handle_adjust(query)
            except Exception as e:
                log("adjust_edges handler error:", repr(e))
                traceback.print_exc(file=sys.stderr)

    def _handle_adjust(self, query):
        with self.lock:
            ep = self.ep.get("adjust")
            if ep is None or not self.server_up:
                return
            p = query.payload
            payload = p.to_bytes() if p is not None else b""
            reason = None
            req = None
            if not payload:
                reason = ("empty payload (rmw_zenoh: 'ServiceData take_request payload is empty')"
                          if isinstance(self.wire, RmwZenohWire) else
                          "empty request (the bridge forwards a bare request header the DDS server cannot deserialise)")
            if reason is None and payload:
                try:
                    req = self.types.decode(payload, "nav2_msgs/msg/DynamicEdges_Request")
                except Exception as e:
                    reason = f"could not deserialize request: {e}"
            meta = None
            if reason is None:
                meta, reason = self.wire.check_request(query)
            if reason is None and getattr(self, "drop_next", 0) > 0:
                # A server that does not answer (as one that cannot parse the attachment).
                self.drop_next -= 1
                self.dropped = getattr(self, "dropped", 0) + 1
                emit({"event": "request_dropped", "left": self.drop_next})
                return
            if reason is not None:
                self.rejected += 1
                emit({"event": "request_rejected", "reason": reason})
                return   # no reply: the query is finalized with zero replies
            closed = [int(x) for x in req.closed_edges]
            opened = [int(x) for x in req.opened_edges]
            adj = [(int(e.edgeid), float(e.cost)) for e in req.adjust_edges]
            self.scorers.adjust(closed, opened, adj)
            self.requests += 1
            rep = self.types.cdr(self.types.T("nav2_msgs/msg/DynamicEdges_Response")(success=True),
                                 "nav2_msgs/msg/DynamicEdges_Response")
            ev = {"event": "adjust_edges", "edges": len(adj), "closed": len(closed), "opened": len(opened),
                  "sender": meta.get("sender", "")}
            if "seq" in meta:
                ev["seq"] = meta["seq"]
            self.wire.reply(query, ep, rep, meta)
        emit(ev)

    # ------------------------------------------------------------------ action services
    def _service_meta(self, query, name):
        meta, reason = self.wire.check_request(query)
        if reason:
            log(f"{name}: request dropped: {reason}")
        return meta

    def _on_send_goal(self, query):
        with query:
            try:
                meta = self._service_meta(query, "send_goal")
                if meta is None:
                    return
                req = self.types.decode(query.payload.to_bytes(),
                                        "nav2_msgs/msg/ComputeAndTrackRoute_SendGoal_Request")
                uid = bytes(req.goal_id.uuid)
                g = req.goal
                with self.lock:
                    if g.use_poses:
                        gx, gy = g.goal.pose.position.x, g.goal.pose.position.y
                        goal_node = min(self.graph.nodes, key=lambda n: math.hypot(n.x - gx, n.y - gy)).id
                        start_node = None
                        if g.use_start:
                            sx, sy = g.start.pose.position.x, g.start.pose.position.y
                            start_node = min(self.graph.nodes, key=lambda n: math.hypot(n.x - sx, n.y - sy)).id
                    else:
                        goal_node, start_node = int(g.goal_id), int(g.start_id)
                    ok = goal_node in self.graph.id_to_idx and (start_node is None or start_node in self.graph.id_to_idx)
                    stamp = now_ns()
                    T = self.types.T
                    rep = T("nav2_msgs/msg/ComputeAndTrackRoute_SendGoal_Response")(
                        accepted=bool(ok and self.action_up),
                        stamp=T("builtin_interfaces/msg/Time")(sec=stamp // 10**9, nanosec=stamp % 10**9))
                    self.wire.reply(query, self.ep["send_goal"],
                                    self.types.cdr(rep, "nav2_msgs/msg/ComputeAndTrackRoute_SendGoal_Response"), meta)
                if ok:
                    self.cmdq.put(("navigate", {"goal": goal_node, "start": start_node, "uuid": uid,
                                                "source": "send_goal"}, None))
                    with self.cond:
                        self.cond.notify_all()
            except Exception as e:
                log("send_goal error:", repr(e))

    def _on_cancel_goal(self, query):
        with query:
            try:
                meta = self._service_meta(query, "cancel_goal")
                if meta is None:
                    return
                req = self.types.decode(query.payload.to_bytes(), "action_msgs/msg/CancelGoal_Request")
                uid = bytes(req.goal_info.goal_id.uuid)
                st = req.goal_info.stamp
                stamp = st.sec * 10**9 + st.nanosec
                with self.lock:
                    canceling = []
                    code = 0
                    zero = uid == bytes(16)
                    for g in self.goals:
                        match = (not zero and g.uuid == uid) or (zero and stamp == 0) or \
                                (stamp != 0 and g.stamp_ns <= stamp)
                        if match and g.status in (ACCEPTED, EXECUTING):
                            canceling.append(g)
                    if not canceling and not zero:
                        known = [g for g in self.goals if g.uuid == uid]
                        code = 3 if known else 2   # ERROR_GOAL_TERMINATED / ERROR_UNKNOWN_GOAL_ID
                    T = self.types.T
                    infos = [T("action_msgs/msg/GoalInfo")(
                        goal_id=T("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(g.uuid, dtype=np.uint8)),
                        stamp=T("builtin_interfaces/msg/Time")(sec=g.stamp_ns // 10**9, nanosec=g.stamp_ns % 10**9))
                        for g in canceling]
                    rep = T("action_msgs/msg/CancelGoal_Response")(return_code=code, goals_canceling=infos)
                    for g in canceling:
                        g.status = CANCELING
                        g.cancel_req = True
                    if canceling:
                        self.publish_status()
                    self.wire.reply(query, self.ep["cancel_goal"],
                                    self.types.cdr(rep, "action_msgs/msg/CancelGoal_Response"), meta)
                    self.cond.notify_all()
            except Exception as e:
                log("cancel_goal error:", repr(e))

    def _on_get_result(self, query):
        deferred = False
        try:
            meta = self._service_meta(query, "get_result")
            if meta is None:
                return
            req = self.types.decode(query.payload.to_bytes(), "nav2_msgs/msg/ComputeAndTrackRoute_GetResult_Request")
            uid = bytes(req.goal_id.uuid)
            with self.lock:
                g = next((x for x in self.goals if x.uuid == uid), None)
                if g is None:
                    self._send_result(query, meta, None)
                elif g.status in (SUCCEEDED, CANCELED, ABORTED):
                    self._send_result(query, meta, g)
                else:
                    g.result_waiters.append((query, meta))   # answered when the goal ends
                    deferred = True
        except Exception as e:
            log("get_result error:", repr(e))
        finally:
            if not deferred:
                try:
                    query.drop()
                except Exception:
                    pass

    def _send_result(self, query, meta, g):
        T = self.types.T
        if g is None:
            status, dur, code, msg = 0, 0, 0, ""
        else:
            status = g.status
            dur = int(((g.terminal_ns or now_ns()) - g.stamp_ns))
            code, msg = g.error_code, g.error_msg
        res = T("nav2_msgs/msg/ComputeAndTrackRoute_Result")(
            execution_duration=T("builtin_interfaces/msg/Duration")(sec=dur // 10**9, nanosec=dur % 10**9),
            error_code=code, error_msg=msg)
        rep = T("nav2_msgs/msg/ComputeAndTrackRoute_GetResult_Response")(status=status, result=res)
        try:
            ep = self.ep.get("get_result")
            if ep is not None:
                self.wire.reply(query, ep, self.types.cdr(
                    rep, "nav2_msgs/msg/ComputeAndTrackRoute_GetResult_Response"), meta)
        finally:
            try:
                query.drop()
            except Exception:
                pass

    # ------------------------------------------------------------------ messages
    def _time(self, ns):
        return self.types.T("builtin_interfaces/msg/Time")(sec=ns // 10**9, nanosec=ns % 10**9)

    def publish_status(self):
        if not self.action_up:
            return
        T = self.types.T
        nowt = now_ns()
        self.goals = [g for g in self.goals
                      if g.terminal_ns is None or nowt - g.terminal_ns < RESULT_TIMEOUT_S * 1e9]
        lst = []
        for g in self.goals:
            info = T("action_msgs/msg/GoalInfo")(
                goal_id=T("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(g.uuid, dtype=np.uint8)),
                stamp=self._time(g.stamp_ns))
            lst.append(T("action_msgs/msg/GoalStatus")(goal_info=info, status=g.status))
        msg = T(STATUS_T)(status_list=lst)
        self.wire.put(self.ep["status"], self.types.cdr(msg, STATUS_T))

    def make_route_msg(self, route):
        T = self.types.T
        P = T("geometry_msgs/msg/Point")
        nodes = [T("nav2_msgs/msg/RouteNode")(nodeid=route.start.id, position=P(x=float(route.start.x),
                                                                              y=float(route.start.y), z=0.0))]
        edges = []
        for e in route.edges:
            edges.append(T("nav2_msgs/msg/RouteEdge")(edgeid=e.id, start=P(x=float(e.start.x), y=float(e.start.y), z=0.0),
                                                      end=P(x=float(e.end.x), y=float(e.end.y), z=0.0)))
            nodes.append(T("nav2_msgs/msg/RouteNode")(nodeid=e.end.id, position=P(x=float(e.end.x),
                                                                                y=float(e.end.y), z=0.0)))
        hdr = T("std_msgs/msg/Header")(stamp=self._time(now_ns()), frame_id="map")
        return T("nav2_msgs/msg/Route")(header=hdr, route_cost=float(route.cost), nodes=nodes, edges=edges)

    def densify(self, route, closest, curr_edge):
        """PathConverter::densify without corner smoothing (smooth_corners default false)."""
        dens = F32(self.a.path_density)
        pts = []

        def interp(x0, y0, x1, y1):
            x0, y0, x1, y1 = F32(x0), F32(y0), F32(x1), F32(y1)
            mag = np.hypot(F32(x1 - x0), F32(y1 - y0))
            num = int(math.ceil(float(mag / dens)))
            if num < 1:
                return
            step = F32(mag / F32(num))
            ux, uy = F32((x1 - x0) / mag), F32((y1 - y0) / mag)
            x, y = x0, y0
            pts.append((float(x), float(y)))
            for _ in range(num - 1):
                x = F32(x + F32(ux * step))
                y = F32(y + F32(uy * step))
                pts.append((float(x), float(y)))

        if curr_edge is not None:
            interp(closest[0], closest[1], curr_edge.end.x, curr_edge.end.y)
        if route.edges:
            sx, sy = route.edges[0].start.x, route.edges[0].start.y
            for i in range(len(route.edges) - 1):
                e = route.edges[i]
                interp(sx, sy, e.end.x, e.end.y)
                sx, sy = e.end.x, e.end.y
            last = route.edges[-1]
            interp(sx, sy, last.end.x, last.end.y)
            pts.append((float(last.end.x), float(last.end.y)))
        else:
            pts.append((float(route.start.x), float(route.start.y)))
        yaws = []
        for i in range(len(pts) - 1):
            yaws.append(math.atan2(pts[i + 1][1] - pts[i][1], pts[i + 1][0] - pts[i][0]))
        if route.edges:
            le = route.edges[-1]
            yaws.append(math.atan2(float(le.end.y - le.start.y), float(le.end.x - le.start.x)))
        else:
            yaws.append(0.0)
        T = self.types.T
        P, Q = T("geometry_msgs/msg/Point"), T("geometry_msgs/msg/Quaternion")
        Pose, PS, H = T("geometry_msgs/msg/Pose"), T("geometry_msgs/msg/PoseStamped"), T("std_msgs/msg/Header")
        empty = H(stamp=self._time(0), frame_id="")
        poses = [PS(header=empty, pose=Pose(position=P(x=x, y=y, z=0.0),
                                            orientation=Q(x=0.0, y=0.0, z=math.sin(yw / 2), w=math.cos(yw / 2))))
                 for (x, y), yw in zip(pts, yaws)]
        return T("nav_msgs/msg/Path")(header=H(stamp=self._time(now_ns()), frame_id="map"), poses=poses)

    def publish_feedback(self, g, rerouted, next_id, last_id, edge_id, ops):
        if not self.action_up:
            return
        T = self.types.T
        fb = T("nav2_msgs/msg/ComputeAndTrackRoute_Feedback")(
            last_node_id=last_id, next_node_id=next_id, current_edge_id=edge_id, route=g.route_msg,
            path=g.path_msg, operations_triggered=list(ops), rerouted=rerouted)
        msg = T("nav2_msgs/msg/ComputeAndTrackRoute_FeedbackMessage")(
            goal_id=T("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(g.uuid, dtype=np.uint8)), feedback=fb)
        stamp = now_ns()
        drop = getattr(self, "drop_feedback", None)
        if drop is not None and drop > 0:
            self.drop_feedback = drop - 1
            drop = None
        if drop == 0:
            # Numbered and never sent, as zenoh's Drop loses a message under congestion.
            self.drop_feedback = None
            self.wire.lose(self.ep["feedback"])
            log(f"feedback DROPPED goal={g.hex[:8]} next={next_id} last={last_id} edge={edge_id}")
        else:
            self.wire.put(self.ep["feedback"],
                          self.types.cdr(msg, "nav2_msgs/msg/ComputeAndTrackRoute_FeedbackMessage"), stamp)
        log(f"feedback goal={g.hex[:8]} rerouted={rerouted} next={next_id} last={last_id} edge={edge_id} ops={ops}")
        ids = (g.hex, rerouted, next_id, last_id, edge_id)
        if ids != getattr(self, "_last_feedback_ids", None):
            # One event per change of ids (not per repeat), stamped as the attachment is.
            self._last_feedback_ids = ids
            emit({"event": "feedback", "goal_id": g.hex, "rerouted": rerouted, "next": next_id,
                  "last": last_id, "edge": edge_id, "stamp_ns": stamp})

    # ------------------------------------------------------------------ goal handling (sim thread)
    def robot_edge(self):
        if self.segs and self.segs[0].edge is not None:
            return self.segs[0].edge
        return self.stop_edge

    def current_node_for_start(self):
        """The node a new goal starts from: the node the robot stands on; when it is on (or
        stopped on) an edge, the nearer end of that edge (ties: the edge's end); when it is
        approaching a node off the graph's edges, that node."""
        if not self.segs and self.at_node is not None:
            return self.at_node
        e = self.robot_edge()
        if e is not None:
            ds = math.hypot(self.rx - e.start.x, self.ry - e.start.y)
            de = math.hypot(self.rx - e.end.x, self.ry - e.end.y)
            return e.start if ds < de else e.end
        if self.segs:
            tx, ty = self.segs[0].x1, self.segs[0].y1
        else:
            tx, ty = self.rx, self.ry
        return min(self.graph.nodes, key=lambda n: math.hypot(n.x - tx, n.y - ty))

    def start_goal(self, uid, goal_id, start_id, source):
        if goal_id not in self.graph.id_to_idx:
            return f"unknown goal node {goal_id}"
        if start_id is not None and start_id not in self.graph.id_to_idx:
            return f"unknown start node {start_id}"
        if not self.action_up:
            return "route server is down"
        goal_node = self.graph.node(goal_id)
        start_node = self.graph.node(start_id) if start_id is not None else self.current_node_for_start()
        g = Goal(uid, goal_node, start_node, source)
        old = self.goal
        self.goals.append(g)
        self.goal = g
        self.publish_status()        # accepted + executing (ACCEPT_AND_EXECUTE): one status
        if old is not None and old.status in (ACCEPTED, EXECUTING, CANCELING):
            # SimpleActionServer::accept_pending_goal aborts the previous goal
            self.finish(old, ABORTED, reason="preempted")
        self.plan(g, first=True)
        return None

    def finish(self, g, status, reason=None, code=0, msg=""):
        g.status = status
        g.terminal_ns = now_ns()
        g.error_code, g.error_msg = code, msg
        self.publish_status()
        for q, meta in g.result_waiters:
            self._send_result(q, meta, g)
        g.result_waiters = []
        ev = {"event": "goal_done", "goal_id": g.hex, "status": STATUS_NAME[status]}
        if status != SUCCEEDED:
            self.hold_armed = None
        if status == SUCCEEDED:
            ev["at"], ev["at_kind"] = g.goal_node.id, "node"
        else:
            e = self.robot_edge() or g.cur
            if e is not None:
                ev["at"], ev["at_kind"] = e.id, "edge"
            else:
                ev["at"], ev["at_kind"] = self.current_node_for_start().id, "node"
        if reason:
            ev["reason"] = reason
        if code:
            ev["error_code"] = code
        ev["wall_s"] = round(time.time() - g.start_wall, 6)
        if self.goal is g:
            self.goal = None
        emit(ev)

    def stop_robot(self):
        """The robot stops where it is (cancel / abort / preemption of tracking)."""
        if self.segs:
            self.stop_edge = self.segs[0].edge
            self.at_node = None
            if self.stop_edge is None:
                # stopped while approaching a node off an edge: treat as standing at that node's approach
                self.at_node = None
        self.segs = []
        self.trav = None

    def plan(self, g, first=False):
        """RouteServer::processRouteRequest body for one (re)plan, then RouteTracker::trackRoute start."""
        try:
            if g.rr_start_id is not None:
                start = self.graph.node(g.rr_start_id)
            else:
                start = g.start_node
            route = find_route(self.graph, self.scorers, start, g.goal_node)
        except (NoValidRoute, NoValidGraph) as e:
            self.stop_robot()
            self.finish(g, ABORTED, reason=type(e).__name__, code=e.code, msg=str(e))
            return
        # GoalIntentExtractor::pruneStartandGoal
        last_curr = g.rr_curr_edge
        g.rr_curr_edge = None
        first_time = g.first_time
        g.first_time = False
        pruned = None
        if route.edges and not first_time:
            sx, sy = (g.rr_pose if g.rr_pose is not None else (float(start.x), float(start.y)))
            f0, nx = route.start, route.edges[0].end
            vrx, vry = float(nx.x - f0.x), float(nx.y - f0.y)
            vpx, vpy = sx - float(f0.x), sy - float(f0.y)
            dot = normalized_dot(vrx, vry, vpx, vpy)
            cp = closest_point(sx, sy, float(f0.x), float(f0.y), float(nx.x), float(nx.y))
            if dot > 1e-6 and math.hypot(vpx, vpy) > self.a.min_prune_dist_from_start and \
                    math.hypot(cp[0] - sx, cp[1] - sy) <= self.a.max_prune_dist_from_edge:
                if last_curr is not None and last_curr is route.edges[0]:
                    g.rr_closest = cp
                    g.rr_curr_edge = route.edges[0]
                pruned = route.edges[0]
                route = Route(nx, route.edges[1:], F32(route.cost - route.edges[0].end.traversal_cost),
                              route.edge_costs[1:])
        g.route = route
        emit({"event": "route", "goal_id": g.hex, "nodes": [route.start.id] + [e.end.id for e in route.edges],
              "edges": [e.id for e in route.edges], "cost": float(route.cost), "edge_costs": route.edge_costs,
              **({"pruned_edge": pruned.id} if pruned is not None else {}),
              **({"rerouted": True} if not first else {})})
        g.route_msg = self.make_route_msg(route)
        g.path_msg = self.densify(route, g.rr_closest, g.rr_curr_edge)
        # the robot follows the new path
        self.set_motion(g, route)
        # RouteTracker::trackRoute start
        g.last = g.cur = None
        g.idx = -1
        g.within = False
        g.next = route.start
        if g.rr_curr_edge is not None:
            g.cur = g.rr_curr_edge
            g.last = g.cur.start
            self.publish_feedback(g, True, route.start.id, g.last.id, g.cur.id, [])
        else:
            self.publish_feedback(g, True, route.start.id, 0, 0, [])
        self.tracker_cycle(g)

    def set_motion(self, g, route):
        segs = []
        x, y = self.rx, self.ry
        keep_trav = False
        if g.rr_curr_edge is not None:
            e = g.rr_curr_edge
            segs.append(Seg(x, y, float(e.end.x), float(e.end.y), e, False))
            keep_trav = self.trav is not None and self.trav[0] is e
            x, y = float(e.end.x), float(e.end.y)
        else:
            tx, ty = float(route.start.x), float(route.start.y)
            if math.hypot(tx - x, ty - y) > 1e-9:
                segs.append(Seg(x, y, tx, ty, None, False))
            x, y = tx, ty
        for e in route.edges:
            segs.append(Seg(float(e.start.x), float(e.start.y), float(e.end.x), float(e.end.y), e, True))
        if not keep_trav:
            self.trav = None
        self.segs = segs
        self.at_node = None if segs else self.at_node
        self.stop_edge = None

    # ---- tracker cycle (RouteTracker::trackRoute loop body + OperationsManager::process)
    def node_achieved(self, g):
        nx, ny = float(g.next.x), float(g.next.y)
        dx, dy = nx - self.rx, ny - self.ry
        dist = math.hypot(dx, dy)
        boundary = (g.idx == len(g.route.edges) - 1) or (g.idx == -1 and g.cur is None)
        in_radius = dist <= (self.a.boundary_radius if boundary else self.a.radius)
        if dist < 1e-4 or (not in_radius and g.within):
            return True
        g.within = in_radius
        if boundary:
            return g.within
        if g.within:
            last = g.cur.start
            n_x, n_y = nx - float(last.x), ny - float(last.y)
            n_mag = math.hypot(n_x, n_y)
            fut = g.route.edges[g.idx + 1].end
            m_x, m_y = float(fut.x) - nx, float(fut.y) - ny
            m_mag = math.hypot(m_x, m_y)
            if n_mag < 1e-6 or m_mag < 1e-6:
                return True
            bx = n_x * m_mag + m_x * n_mag
            by = n_y * m_mag + m_y * n_mag
            return normalized_dot(bx, by, dx, dy) <= 0
        return False

    def tracker_cycle(self, g):
        if g is not self.goal or g.status not in (EXECUTING, CANCELING):
            return
        if g.cancel_req:
            # tracker returns INTERRUPTED; isRequestValid -> terminate_all -> canceled
            self.stop_robot()
            self.finish(g, CANCELED)
            return
        status_change = completed = False
        if self.node_achieved(g):
            status_change = True
            g.within = False
            g.last = g.next
            g.idx += 1
            if g.idx < len(g.route.edges):
                g.cur = g.route.edges[g.idx]
                g.next = g.cur.end
            else:
                g.cur = None
                g.next = None
                completed = True
        ops = []
        reroute = False
        if status_change:
            node = g.last
            entered = g.cur
            exited = g.route.edges[g.idx - 1] if g.idx > 0 else None
            if g.idx == 0 and g.rr_curr_edge is not None:
                exited = g.rr_curr_edge
            for o in node.operations:
                if o.get("trigger") == "NODE":
                    ops.append(str(o.get("type")))
            for obj, trig in ((entered, "ON_ENTER"), (exited, "ON_EXIT")):
                if obj is not None:
                    for o in obj.operations:
                        if o.get("trigger") == trig:
                            ops.append(str(o.get("type")))
            ops += [o for o in self.ops_cfg if o in STATUS_OPS]
        query_ops = [o for o in self.ops_cfg if o in QUERY_OPS]
        ops += query_ops
        if g.pending_ops:
            ops += g.pending_ops
            g.pending_ops = []
        if g.reroute_req:
            g.reroute_req = False
            reroute = True
            if "ReroutingService" not in ops:
                ops.append("ReroutingService")
        if completed:
            self.publish_feedback(g, False, 0, g.last.id, 0, ops)
            self.finish(g, SUCCEEDED)
            return
        if (status_change or ops) and g.cur is not None:
            only_periodic = not status_change and ops == query_ops and not reroute
            t = time.time()
            if not only_periodic or t - self.last_query_fb >= 1.0 / self.a.query_ops_max_hz:
                if only_periodic:
                    self.last_query_fb = t
                self.publish_feedback(g, False, g.next.id, g.last.id, g.cur.id, ops)
        if reroute:
            if g.last is not None:
                g.rr_start_id = g.last.id
                g.rr_pose = (self.rx, self.ry)
            else:
                g.rr_start_id = None
                g.rr_pose = None
            g.rr_curr_edge = g.cur
            self.plan(g)

    # ---- robot motion
    def advance(self, dt):
        """Drive the segments for dt scripted seconds; an edge's speed is speed / factor(edge)."""
        t_left = dt
        while t_left > 1e-12 and self.segs:
            s = self.segs[0]
            if s.edge is not None and s.full and s.done == 0.0 and (self.trav is None or self.trav[0] is not s.edge):
                t0 = self.t_s + (dt - t_left)
                self.trav = (s.edge, t0, self.wall_of(t0))
                self.trav_held = 0.0
            now_s = self.t_s + (dt - t_left)
            limit = s.length
            armed = self.hold_armed
            if armed is not None and s.edge is not None and s.edge.id == armed[0] and \
                    self.trav is not None and self.trav[0] is s.edge:
                if s.done >= min(armed[2], s.length) - 1e-9:
                    self.hold_armed = None
                    self.hold_start, self.hold_end = now_s, now_s + armed[1]
                    log(f"hold {armed[1]} s on edge {armed[0]} at {s.done:.3f} m")
                else:
                    limit = min(armed[2], s.length)
            if now_s < self.hold_end - 1e-12:
                # held ("hold" command): the robot stands where it is, the clock runs on
                h = min(t_left, self.hold_end - now_s)
                if self.trav is not None:
                    self.trav_held += h
                t_left -= h
                continue
            if s.length > 0:
                self.heading = math.atan2(s.y1 - s.y0, s.x1 - s.x0)
            factor = self.factors.get(s.edge.id, 1.0) if s.edge is not None else 1.0
            v = self.speed / factor
            if limit < s.length:
                # drive up to where an armed hold begins, then go round again
                t_need = (limit - s.done) / v
                if t_need <= t_left:
                    t_left -= t_need
                    s.done = limit
                    fr = s.done / s.length
                    self.rx = s.x0 + (s.x1 - s.x0) * fr
                    self.ry = s.y0 + (s.y1 - s.y0) * fr
                    continue
            t_need = (s.length - s.done) / v
            if t_need <= t_left:
                t_left -= t_need
                s.done = s.length
                self.rx, self.ry = s.x1, s.y1
                self.segs.pop(0)
                if s.edge is not None and self.trav is not None and self.trav[0] is s.edge:
                    t_fin = self.t_s + (dt - t_left)
                    e = s.edge
                    emit({"event": "edge_done", "goal_id": self._goal_hex_for_edge(), "edge": e.id,
                          "start": e.start.id, "end": e.end.id, "true_s": round(t_fin - self.trav[1], 6),
                          "wall_s": round(self.wall_of(t_fin) - self.trav[2], 6),
                          "held_s": round(self.trav_held, 6)})
                self.trav = None
                if not self.segs:
                    self.at_node = min(self.graph.nodes, key=lambda n: math.hypot(n.x - self.rx, n.y - self.ry))
                    self.stop_edge = None
                    self.hold_armed = None    # arrived: an armed hold ends unused
            else:
                s.done += v * t_left
                fr = s.done / s.length if s.length > 0 else 1.0
                self.rx = s.x0 + (s.x1 - s.x0) * fr
                self.ry = s.y0 + (s.y1 - s.y0) * fr
                t_left = 0.0
        self.t_s += dt

    # ---- odometry (nav_msgs/Odometry at --odom-rate scripted Hz)
    def twist_at(self, t):
        """(linear.x, angular.z) of the robot at scripted time t, in its own frame: the robot
        drives forward along its segment at speed / factor, turns instantly at corners (no
        rotation in place), and stands still while held or idle."""
        if self.hold_start <= t < self.hold_end or not self.segs:
            return 0.0, 0.0
        s = self.segs[0]
        factor = self.factors.get(s.edge.id, 1.0) if s.edge is not None else 1.0
        return self.speed / factor, 0.0

    def publish_odom_until(self, t):
        """Publishes every odometry sample due at or before scripted time t, each stamped
        (header and rmw_zenoh attachment) with the wall time of its own scripted instant."""
        ep = self.ep.get("odom")
        if ep is None or self.odom_rate <= 0:
            return
        period = 1.0 / self.odom_rate
        if self.next_odom_t is None or t - self.next_odom_t > 5.0 + period:
            # first sample, or far behind (the process stalled): samples in between are lost
            self.next_odom_t = t
        while self.next_odom_t <= t + 1e-12:
            ts = self.next_odom_t
            vx, wz = self.twist_at(ts)
            self.put_odom(ep, ts, vx, wz)
            self.next_odom_t = ts + period

    def put_odom(self, ep, ts, vx, wz):
        T = self.types.T
        stamp = int(self.wall_of(ts) * 1e9)
        V3, Q = T("geometry_msgs/msg/Vector3"), T("geometry_msgs/msg/Quaternion")
        yaw = self.heading
        pose = T("geometry_msgs/msg/PoseWithCovariance")(
            pose=T("geometry_msgs/msg/Pose")(
                position=T("geometry_msgs/msg/Point")(x=float(self.rx), y=float(self.ry), z=0.0),
                orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
            covariance=ODOM_COVARIANCE)
        twist = T("geometry_msgs/msg/TwistWithCovariance")(
            twist=T("geometry_msgs/msg/Twist")(linear=V3(x=float(vx), y=0.0, z=0.0),
                                               angular=V3(x=0.0, y=0.0, z=float(wz))),
            covariance=ODOM_COVARIANCE)
        msg = T(ODOM_T)(header=T("std_msgs/msg/Header")(stamp=self._time(stamp), frame_id="odom"),
                        child_frame_id="base_link", pose=pose, twist=twist)
        self.wire.put(ep, self.types.cdr(msg, ODOM_T), stamp)

    def _goal_hex_for_edge(self):
        return self.goal.hex if self.goal is not None else (self.goals[-1].hex if self.goals else None)

    # ------------------------------------------------------------------ main sim loop
    def wall_of(self, t):
        """Wall time of scripted time t on the current loop's timeline."""
        aw, a_s = self.anchor
        return aw + (t - a_s) * self.time_scale

    def sim_loop(self):
        dt_s = 1.0 / self.a.tracker_rate
        max_steps = 400
        with self.lock:
            self.t_wall = time.time()
            self.anchor = (self.t_wall, self.t_s)
        while not self.stop.is_set():
            with self.lock:
                now = time.time()
                if not (self.segs or self.goal is not None):
                    # idle: the scripted clock just follows the wall clock
                    self.t_s += (now - self.t_wall) / self.time_scale
                    self.t_wall = now
                self.anchor = (self.t_wall, self.t_s)
                self._process_cmds()
                if self.restart_at is not None and time.time() >= self.restart_at:
                    self._come_back()
                now = time.time()
                target = self.t_s + (now - self.t_wall) / self.time_scale
                moving = bool(self.segs) or self.goal is not None
                if not moving:
                    self.t_s = target
                    self.t_wall = now
                    self.anchor = (self.t_wall, self.t_s)
                    self.publish_odom_until(self.t_s)
                else:
                    self.anchor = (self.t_wall, self.t_s)
                    step = dt_s
                    if (target - self.t_s) / dt_s > max_steps:
                        step = (target - self.t_s) / max_steps
                    steps = 0
                    while self.t_s + step <= target + 1e-12 and steps <= max_steps:
                        self.advance(step)
                        self.publish_odom_until(self.t_s)
                        steps += 1
                        if self.goal is not None:
                            self.tracker_cycle(self.goal)
                        self._process_cmds()
                    self.t_wall = now - (target - self.t_s) * self.time_scale
                wait = max(0.002, min(0.05, dt_s * self.time_scale)) if moving else 0.05
                self.cond.wait(wait)

    def _process_cmds(self):
        while True:
            try:
                cmd, args, reply = self.cmdq.get_nowait()
            except queue.Empty:
                return
            try:
                self._exec(cmd, args, reply)
            except Exception as e:
                log("command error", cmd, repr(e))
                traceback.print_exc(file=sys.stderr)
                if reply is not None:
                    emit({"event": "error", "cmd": cmd, "reason": f"internal error: {e}"})

    def _exec(self, cmd, args, reply):
        def ok(**kw):
            if reply is not None:
                emit({"event": "ok", "cmd": cmd, **kw})

        def err(reason):
            if reply is not None:
                emit({"event": "error", "cmd": cmd, "reason": reason})

        if cmd == "navigate":
            uid = args.get("uuid") or uuid.uuid4().bytes
            e = self.start_goal(uid, args["goal"], args.get("start"), args.get("source", "stdin"))
            if e:
                err(e)
            # ok for stdin navigate was sent at once by the reader
        elif cmd in ("cancel", "abort", "operation", "reroute"):
            g = self.goal
            if g is None:
                return err("no active goal")
            if cmd == "cancel":
                if g.status != CANCELING:
                    g.status = CANCELING
                    g.cancel_req = True
                    self.publish_status()
                self.stop_robot()
                self.tracker_cycle(g)
                ok(goal_id=g.hex)
            elif cmd == "abort":
                self.stop_robot()
                self.finish(g, ABORTED, reason=args.get("reason", "tracker failure"),
                            code=int(args.get("error_code", 400)), msg="Route tracker failed")
                ok(goal_id=g.hex)
            elif cmd == "operation":
                published = g.cur is not None
                g.pending_ops.append(str(args.get("name", "CollisionMonitor")))
                self.tracker_cycle(g)
                ok(goal_id=g.hex, published=published)
            else:
                g.reroute_req = True
                self.tracker_cycle(g)
                ok(goal_id=g.hex)
        elif cmd == "hold":
            d = float(args["s"])
            if not self.segs:
                return err("the robot is not driving")
            if args.get("edge") is not None:
                # armed: the hold begins once the robot is after_m into edge E (now if it is)
                eid, after = int(args["edge"]), float(args.get("after_m", 0.0))
                if not any(x.edge is not None and x.edge.id == eid for x in self.segs):
                    return err(f"edge {eid} is not ahead on the robot's path")
                self.hold_armed = (eid, d, after)
                ok(s=d, edge=eid, after_m=after, armed=True)
                return
            self.hold_start = self.t_s
            self.hold_end = max(self.hold_end, self.t_s + d)
            e = self.robot_edge()
            ok(s=d, edge=e.id if e is not None else None, until_s=round(self.hold_end - self.t_s, 6))
        elif cmd == "restart":
            down = float(args.get("down_s", 1.0))
            mode = args.get("mode", "lifecycle")
            if mode not in ("lifecycle", "process"):
                return err("mode must be lifecycle or process")
            if self.restart_at is not None:
                return err("already restarting")
            if self.goal is not None:
                self.stop_robot()
                self.finish(self.goal, ABORTED, reason="route server restart")
            self.undeclare_server()
            self.undeclare_action()
            self.scorers.clear()
            self.goals = []          # a new action server starts with no goal handles
            self.restart_mode = mode
            if mode == "process":
                self.ep.pop("odom", None)     # closed with the session
                self.undeclare_node()
                self.close_session()
                self.tokens = set()
            self.restart_at = time.time() + down
            ok(down_s=down, mode=mode)
        else:
            err("unknown command")

    def _come_back(self):
        self.restart_at = None
        if self.restart_mode == "process":
            self.open_session()
            self.wire.next_entity = 1 if isinstance(self.wire, RmwZenohWire) else 0
            self.declare_node()
        self.declare_action()
        self.declare_server()
        if self.restart_mode == "process":
            self.declare_odom()
        emit({"event": "ready", "wire": self.wire.name, "zid": str(self.session.zid()),
              "service_key": self.ep["adjust"].key, "type_hash": self.hash_dyn, "restarted": True})

    # ------------------------------------------------------------------ stdin commands
    def handle_line(self, line):
        line = line.strip()
        if not line:
            return
        try:
            c = json.loads(line)
            if not isinstance(c, dict):
                raise ValueError("command is not a JSON object")
        except Exception as e:
            emit({"event": "error", "cmd": None, "reason": f"bad json: {e}"})
            return
        cmd = c.get("cmd")
        try:
            if cmd == "quit":
                emit({"event": "ok", "cmd": "quit"})
                self.stop.set()
            elif cmd == "costs":
                with self.lock:
                    emit({"event": "ok", "cmd": "costs",
                          "costs": {str(k): float(v) for k, v in sorted(self.scorers.penalties.items())},
                          "closed": sorted(self.scorers.closed), "requests": self.requests,
                          "rejected": self.rejected, "server_up": self.server_up})
            elif cmd == "graph":
                with self.lock:
                    emit({"event": "ok", "cmd": "graph", "tokens": sorted(self.tokens)})
            elif cmd == "set_factor":
                e, fct = int(c["edge"]), float(c["factor"])
                if not (fct > 0 and math.isfinite(fct)):
                    raise ValueError("factor must be a positive number")
                if not any(x.id == e for x in self.graph.edges):
                    raise ValueError(f"unknown edge {e}")
                with self.lock:
                    self.factors[e] = fct
                emit({"event": "ok", "cmd": "set_factor", "edge": e, "factor": fct})
            elif cmd == "drop_feedback":
                after = int(c.get("after", 0))
                if after < 0:
                    raise ValueError("after must be >= 0")
                with self.lock:
                    self.drop_feedback = after
                emit({"event": "ok", "cmd": "drop_feedback", "after": after})
            elif cmd == "navigate":
                goal = int(c["goal"])
                if goal not in self.graph.id_to_idx:
                    raise ValueError(f"unknown goal node {goal}")
                start = c.get("start")
                if start is not None:
                    start = int(start)
                    if start not in self.graph.id_to_idx:
                        raise ValueError(f"unknown start node {start}")
                with self.lock:
                    if not self.action_up:
                        raise ValueError("route server is down")
                uid = uuid.uuid4().bytes
                emit({"event": "ok", "cmd": "navigate", "goal_id": uid.hex()})
                self.cmdq.put(("navigate", {"goal": goal, "start": start, "uuid": uid}, "stdin"))
            elif cmd == "drop_requests":
                n = int(c.get("count", 1))
                if n < 0:
                    raise ValueError("count must be >= 0")
                self.drop_next = n
                emit({"event": "ok", "cmd": "drop_requests", "count": n})
            elif cmd in ("cancel", "abort", "operation", "reroute", "restart", "hold"):
                if cmd == "hold":
                    d = float(c["s"])
                    if not (d >= 0 and math.isfinite(d)):
                        raise ValueError("s must be >= 0 scripted seconds")
                if cmd == "restart":
                    d = float(c.get("down_s", 1.0))
                    if not (d >= 0 and math.isfinite(d)):
                        raise ValueError("down_s must be >= 0")
                self.cmdq.put((cmd, c, "stdin"))
            else:
                emit({"event": "error", "cmd": cmd, "reason": "unknown command"})
                return
        except (KeyError, TypeError, ValueError) as e:
            emit({"event": "error", "cmd": cmd, "reason": f"{type(e).__name__}: {e}"})
            return
        with self.cond:
            self.cond.notify_all()


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--graph", required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--namespace", default="/")
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--scorer", default="KnowmeshTime")
    p.add_argument("--wire", choices=["rmw-zenoh", "ros2dds"], default="rmw-zenoh")
    p.add_argument("--bridge-namespace", default="/")
    p.add_argument("--type-hash-override", default=None)
    p.add_argument("--start-node", type=int, default=None)
    p.add_argument("--speed", type=float, default=0.5)
    p.add_argument("--time-scale", type=float, default=0.05)
    p.add_argument("--distance-weight", type=float, default=0.0)
    # extensions (see CONTROL.md)
    p.add_argument("--radius", type=float, default=2.0, help="radius_to_achieve_node")
    p.add_argument("--boundary-radius", type=float, default=1.0, help="boundary_radius_to_achieve_node")
    p.add_argument("--tracker-rate", type=float, default=50.0, help="tracker_update_rate (scripted Hz)")
    p.add_argument("--path-density", type=float, default=0.05)
    p.add_argument("--min-prune-dist-from-start", type=float, default=0.10)
    p.add_argument("--max-prune-dist-from-edge", type=float, default=8.0)
    p.add_argument("--operations", default="",
                   help="comma list of route operation plugins, e.g. AdjustSpeedLimit,ReroutingService,CollisionMonitor")
    p.add_argument("--odom-rate", type=float, default=20.0,
                   help="nav_msgs/Odometry on <ns>/odom, scripted Hz (0: no odometry)")
    p.add_argument("--query-ops-max-hz", type=float, default=50.0,
                   help="wall-clock cap on the per-cycle feedback that ON_QUERY operations cause")
    a = p.parse_args(argv)
    if a.speed <= 0 or a.time_scale <= 0 or a.tracker_rate <= 0:
        p.error("--speed, --time-scale and --tracker-rate must be > 0")
    if not (a.odom_rate >= 0 and math.isfinite(a.odom_rate)):
        p.error("--odom-rate must be >= 0 (0: no odometry)")
    return a


def main(argv=None):
    a = parse_args(argv)
    try:
        zenoh.init_log_from_env_or("error")
    except Exception:
        pass
    fake = Fake(a)
    if a.start_node is not None and a.start_node not in fake.graph.id_to_idx:
        log(f"unknown --start-node {a.start_node}")
        return 2
    fake.open_session()
    fake.bring_up()

    def on_signal(signum, frame):
        fake.stop.set()
        with fake.cond:
            fake.cond.notify_all()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    sim = threading.Thread(target=fake.sim_loop, name="sim", daemon=True)
    sim.start()

    def reader():
        try:
            for line in sys.stdin:
                if fake.stop.is_set():
                    break
                fake.handle_line(line)
        except Exception as e:
            log("stdin reader error:", repr(e))
        fake.stop.set()
        with fake.cond:
            fake.cond.notify_all()

    rt = threading.Thread(target=reader, name="stdin", daemon=True)
    rt.start()
    while not fake.stop.is_set():
        fake.stop.wait(0.2)
    sim.join(timeout=2.0)
    with fake.lock:
        try:
            if fake.session is not None:
                fake.close_session()
        except Exception:
            pass
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
