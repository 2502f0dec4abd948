#!/usr/bin/env python3
"""Real-ROS 2 route-server stand-in for knowmesh's Nav2 tests.

A real rclpy node (ROS 2 Kilted, Fast DDS) that plays Nav2's Route Server
(nav2_route, branch kilted) beside a scripted robot, and implements the control
interface of tests/nav2/CONTROL.md (JSON lines on stdin, events on stdout,
logs on stderr). Written from Nav2's sources, not from knowmesh's:

- `<ns>/route_server/<scorer>/adjust_edges` (nav2_msgs/srv/DynamicEdges, the
  real generated type) with DynamicEdgesScorer's semantics
  (dynamic_edges_scorer.cpp): closed edges are added, opened ones removed,
  each adjust_edges entry overwrites the stored cost of its edge id, nothing
  is ever forgotten (until the server restarts), an edge never given a cost
  scores 0, a closed edge cannot be traversed; the response is always
  success = true.
- `<ns>/compute_and_track_route` (nav2_msgs/action/ComputeAndTrackRoute, a
  real rclpy ActionServer, so goal/cancel/result services, feedback and the
  transient-local status topic are the real rcl_action ones). The route is a
  Dijkstra search as route_planner.cpp does it (directed edges, float32 sums,
  non-overridable edges use their graph cost, every scorer summed:
  DistanceScorer with --distance-weight, then the DynamicEdgesScorer), the
  route message as utils::toMsg builds it, the dense path as
  path_converter.cpp densifies it (path_density 0.05 m), and the feedback as
  route_tracker.cpp publishes it:
    * at start: rerouted = true, next = route start node, last = 0, edge = 0
      (or, rerouted part-way along the same edge: that edge and its start);
    * every tracker tick (--tracker-rate, wall Hz) the robot pose is checked
      with nodeAchieved(): the start and goal node count as reached inside
      boundary_radius_to_achieve_node (1.0 m), other nodes once the robot is
      inside radius_to_achieve_node (2.0 m) and has crossed the bisector line;
      each node reached publishes (next, last, edge) of the new edge;
    * operations: every tick on which any operation "triggers" publishes the
      feedback again with unchanged ids. NOTE: as in Nav2 (operations_manager
      .cpp updateResult), an ON_QUERY operation such as ReroutingService (one
      of the route server's two default operations) is reported as triggered
      on EVERY tick, so with the default --operations the feedback repeats at
      the tracker rate. Use --operations '' for feedback on events only;
    * at completion: rerouted = false, next = 0, last = goal node, edge = 0,
      then the goal succeeds.
  Cancel -> CANCELED; a new goal while one runs preempts it (the old one is
  ABORTED, as nav2_util::SimpleActionServer::accept_pending_goal does);
  `abort` fails the tracker (ABORTED, error_code OPERATION_FAILED); `reroute`
  does what ReroutingService does (replan from the last node reached with the
  robot's pose, pruning the first edge as goal_intent_extractor.cpp does).
- `navigate` sends the goal through a real rclpy ActionClient in a second
  node of this process ("<ns>/knowmesh_navigator"), so the goal request,
  feedback, status and result travel the real ROS graph (Fast DDS; the DDS
  bridge sees them like any other) rather than being faked in-process.

Command line: as CONTROL.md. --connect/--listen (the zenoh side) start the
DDS bridge (tests/ros2/bridge, --bridge PATH, default $KNOWMESH_ROS2_BRIDGE)
on the same ROS domain, localhost-only, with those endpoints: it listens
where the fake would listen and connects where the fake would connect, so
knowmesh reaches this stand-in the way it reaches the fake with --wire
ros2dds. `ready` is printed once the bridge announces our service on zenoh
(--wait-bridge, 20 s). A small zenoh session of our own (eclipse-zenoh)
answers `graph` with the liveliness tokens seen on zenoh (the bridge's
`@/<zid>/@ros2_lv/...`). `--bridge none` starts no bridge (start one
yourself; then --connect only points our own session at it). --wire must be
`ros2dds`; --bridge-namespace is passed to the bridge; --type-hash-override
is refused (the hash is the generated type support's).

Environment: RMW_IMPLEMENTATION (default rmw_fastrtps_cpp),
ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST), ROS_DOMAIN_ID (--domain
wins). Run with the venv that setup.sh makes.
"""
import argparse
import heapq
import json
import math
import os
import sys
import threading
import time
import uuid

# Environment first: rclpy reads it at init.
def _early_env():
    # Fast DDS is the only RMW in the wheels; LOCALHOST always (a shared machine).
    os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DISTRO", "kilted")
    if "--domain" in sys.argv:
        i = sys.argv.index("--domain")
        if i + 1 < len(sys.argv):
            os.environ["ROS_DOMAIN_ID"] = sys.argv[i + 1]


_early_env()

import numpy as np  # noqa: E402  (float32 arithmetic as nav2_route's floats)
import rclpy  # noqa: E402
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse  # noqa: E402
from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from unique_identifier_msgs.msg import UUID  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from nav2_msgs.action import ComputeAndTrackRoute  # noqa: E402
from nav2_msgs.msg import Route as RouteMsg, RouteEdge, RouteNode  # noqa: E402
from nav2_msgs.srv import DynamicEdges  # noqa: E402

F32 = np.float32
ROUTE_FRAME = "map"
OUT_LOCK = threading.Lock()


def emit(obj):
    with OUT_LOCK:
        sys.stdout.write(json.dumps(obj, separators=(",", ":")) + "\n")
        sys.stdout.flush()


def log(*a):
    sys.stderr.write("[route_server_node] " + " ".join(str(x) for x in a) + "\n")
    sys.stderr.flush()


# --------------------------------------------------------------------------
# Graph (our own reader of Nav2's GeoJSON format, geojson_graph_file_loader.cpp)
# --------------------------------------------------------------------------
class Edge:
    __slots__ = ("edgeid", "start", "end", "cost", "overridable", "metadata", "operations",
                 "length")

    def __init__(self, edgeid, start, end, cost, overridable, metadata, operations):
        self.edgeid, self.start, self.end = edgeid, start, end
        self.cost, self.overridable = cost, overridable
        self.metadata, self.operations = metadata, operations
        self.length = math.hypot(end.x - start.x, end.y - start.y)


class Node:
    __slots__ = ("nodeid", "idx", "x", "y", "edges", "metadata", "operations")

    def __init__(self, nodeid, idx, x, y, metadata, operations):
        self.nodeid, self.idx, self.x, self.y = nodeid, idx, x, y
        self.edges = []
        self.metadata, self.operations = metadata, operations


def _operations(props):
    """Nav2: properties["operations"] is iterated; each has type and trigger."""
    ops = []
    raw = props.get("operations")
    if isinstance(raw, dict):
        raw = list(raw.values())
    for op in raw or []:
        if isinstance(op, dict) and "type" in op:
            trig = op.get("trigger", "NODE")
            trig = {0: "NODE", 1: "ON_ENTER", 2: "ON_EXIT"}.get(trig, str(trig).upper())
            ops.append((op["type"], trig))
    return ops


class Graph:
    def __init__(self, path):
        with open(path) as f:
            gj = json.load(f)
        self.nodes = []
        self.by_id = {}
        edges = []
        for feat in gj["features"]:
            geom = feat.get("geometry", {}).get("type")
            props = feat.get("properties", {})
            if geom == "Point":
                c = feat["geometry"]["coordinates"]
                n = Node(int(props["id"]), len(self.nodes), float(F32(c[0])), float(F32(c[1])),
                         props.get("metadata", {}), _operations(props))
                self.nodes.append(n)
                self.by_id[n.nodeid] = n
            elif geom in ("LineString", "MultiLineString"):
                edges.append(props)
        self.edges = []
        for props in edges:
            s, e = self.by_id[int(props["startid"])], self.by_id[int(props["endid"])]
            ed = Edge(int(props["id"]), s, e, float(props.get("cost", 0.0)),
                      bool(props.get("overridable", True)), props.get("metadata", {}),
                      _operations(props))
            s.edges.append(ed)  # directed: start -> end, file order
            self.edges.append(ed)


# --------------------------------------------------------------------------
# Scorers and planner (edge_scorer.cpp, distance_scorer.cpp,
# dynamic_edges_scorer.cpp, route_planner.cpp)
# --------------------------------------------------------------------------
class DynamicEdgesStore:
    def __init__(self):
        self.lock = threading.Lock()
        self.clear()

    def clear(self):
        with getattr(self, "lock", threading.Lock()):
            self.penalties = {}
            self.closed = set()
            self.requests = 0

    def apply(self, req):
        with self.lock:
            for e in req.closed_edges:
                self.closed.add(int(e))
            for e in req.opened_edges:
                self.closed.discard(int(e))
            for ec in req.adjust_edges:
                self.penalties[int(ec.edgeid)] = float(F32(ec.cost))
            self.requests += 1

    def score(self, edge):
        with self.lock:
            if edge.edgeid in self.closed:
                return None
            return F32(self.penalties.get(edge.edgeid, 0.0))


class NoValidRoute(Exception):
    pass


class Planner:
    def __init__(self, graph, store, distance_weight):
        self.graph, self.store = graph, store
        self.distance_weight = F32(distance_weight)

    def edge_cost(self, edge, blocked):
        if edge.edgeid in blocked or edge.end.nodeid in blocked:
            return None
        if not edge.overridable:
            if edge.cost <= 0.0:
                raise NoValidRoute("Edge %d doesn't contain and cannot compute a valid edge cost!"
                                   % edge.edgeid)
            return F32(edge.cost)
        total = F32(0.0)
        # DistanceScorer (loaded first in Nav2's default list); speed_limit metadata divides
        speed = F32(edge.metadata.get("speed_limit", 1.0)) if isinstance(edge.metadata, dict) \
            else F32(1.0)
        total = F32(total + self.distance_weight * F32(edge.length) / speed)
        dyn = self.store.score(edge)
        if dyn is None:
            return None
        return F32(total + dyn)

    def find(self, start, goal, blocked=()):
        """Dijkstra; returns (edges, per-edge traversal costs, total cost)."""
        if start is goal:
            return [], [], F32(0.0)
        INF = F32(np.finfo(np.float32).max)
        cost = {n.idx: INF for n in self.graph.nodes}
        parent = {}
        trav = {}
        cost[start.idx] = F32(0.0)
        queue = [(F32(0.0), start.idx)]
        while queue:
            c, idx = heapq.heappop(queue)
            if c != cost[idx]:
                continue
            node = self.graph.nodes[idx]
            if node is goal:
                break
            for e in node.edges:
                tc = self.edge_cost(e, blocked)
                if tc is None:
                    continue
                pc = F32(c + tc)
                if pc < cost[e.end.idx]:
                    cost[e.end.idx] = pc
                    parent[e.end.idx] = e
                    trav[e.end.idx] = tc
                    heapq.heappush(queue, (pc, e.end.idx))
        if goal.idx not in parent:
            raise NoValidRoute("Could not find a route to the requested goal!")
        edges, costs = [], []
        idx = goal.idx
        while idx in parent and self.graph.nodes[idx] is not start:
            e = parent[idx]
            edges.append(e)
            costs.append(float(trav[idx]))
            idx = e.start.idx
        edges.reverse()
        costs.reverse()
        return edges, costs, cost[goal.idx]


# --------------------------------------------------------------------------
# The scripted robot: drives legs in scaled real time, pose exact at any time
# --------------------------------------------------------------------------
class Leg:
    __slots__ = ("edge", "x0", "y0", "x1", "y1", "end_node", "true_s", "t0", "t1", "partial",
                 "goal_id", "holds")

    def __init__(self, edge, x0, y0, x1, y1, end_node, true_s, partial):
        self.edge, self.x0, self.y0, self.x1, self.y1 = edge, x0, y0, x1, y1
        self.end_node, self.true_s, self.partial = end_node, true_s, partial
        self.t0 = self.t1 = None
        self.goal_id = None
        self.holds = []     # (wall start, wall end) the robot stands still on this leg

    def held_until(self, now):
        """Wall seconds of this leg's holds before `now`."""
        return sum(max(0.0, min(now, h1) - h0) for h0, h1 in self.holds if now > h0)

    def held(self, now):
        return any(h0 <= now < h1 for h0, h1 in self.holds)


class Robot:
    """Position along a queue of legs; a driver thread emits edge_done events."""

    def __init__(self, graph, start_node, speed, time_scale):
        self.graph, self.speed, self.time_scale = graph, speed, time_scale
        self.factors = {}
        self.lock = threading.RLock()
        self.x, self.y = start_node.x, start_node.y
        self.node = start_node          # node the robot is at (None when mid-leg)
        self.legs = []                  # legs[0] is being driven when its t0 is set
        self.goal_id = None
        self.stopped_on = None          # the leg it stopped on, mid-edge (cancel/abort)
        self.armed = None               # (edge id, scripted s, after_m): a hold for a later leg
        self.wake = threading.Event()
        threading.Thread(target=self._drive, daemon=True).start()

    def factor(self, edge_id):
        return self.factors.get(edge_id, 1.0)

    def _leg_true_s(self, length, edge):
        f = self.factor(edge.edgeid) if edge is not None else 1.0
        return length / self.speed * f

    def pose(self, now=None):
        with self.lock:
            now = time.monotonic() if now is None else now
            if self.legs and self.legs[0].t0 is not None:
                lg = self.legs[0]
                span = lg.t1 - lg.t0 - lg.held_until(lg.t1)
                moved = now - lg.t0 - lg.held_until(now)
                a = 1.0 if span <= 0 else min(1.0, max(0.0, moved / span))
                return lg.x0 + (lg.x1 - lg.x0) * a, lg.y0 + (lg.y1 - lg.y0) * a
            return self.x, self.y

    def twist(self, now):
        """(linear.x, angular.z) at wall time `now`, in the robot's frame and scripted units:
        it drives forward along its leg at speed / factor, turns instantly at corners, and
        stands still while held or with no leg."""
        with self.lock:
            if self.legs and self.legs[0].t0 is not None and now < self.legs[0].t1:
                lg = self.legs[0]
                if lg.held(now):
                    return 0.0, 0.0
                f = self.factor(lg.edge.edgeid) if lg.edge is not None else 1.0
                return self.speed / f, 0.0
            return 0.0, 0.0

    def hold(self, d_s, edge_id=None, after_m=0.0):
        """Stand still d_s scripted seconds: now (on the leg being driven), or, armed, once
        the robot is after_m metres into edge edge_id. Returns what happened."""
        with self.lock:
            cur = self.current()
            if edge_id is None:
                if cur is None:
                    return None
                now = time.monotonic()
                self._add_hold(cur, now, d_s)
                return {"edge": cur.edge.edgeid if cur.edge is not None else None}
            if cur is not None and cur.edge is not None and cur.edge.edgeid == edge_id:
                self._arm(cur, d_s, after_m)
                return {"edge": edge_id, "armed": True}
            # armed for the next leg of that edge (the goal's legs may not be laid yet)
            self.armed = (edge_id, d_s, after_m)
            return {"edge": edge_id, "armed": True}

    def _add_hold(self, lg, at, d_s):
        w = d_s * self.time_scale
        lg.holds.append((at, at + w))
        lg.t1 += w
        self.wake.set()

    def _arm(self, lg, d_s, after_m):
        span = lg.t1 - lg.t0 - lg.held_until(lg.t1)
        length = math.hypot(lg.x1 - lg.x0, lg.y1 - lg.y0)
        frac = 1.0 if length <= 0 else min(1.0, after_m / length)
        # the wall time the robot is after_m into the leg (holds so far included)
        at = lg.t0 + frac * span
        for h0, h1 in sorted(lg.holds):
            if h0 <= at:
                at += h1 - h0
        self._add_hold(lg, max(at, time.monotonic()), d_s)

    def current(self):
        """(edge being driven or None, its start node, its end node, fraction) or node."""
        with self.lock:
            if self.legs and self.legs[0].t0 is not None:
                return self.legs[0]
            return None

    def stop(self):
        """Stop where it is (mid-edge): remaining legs dropped, no edge_done for this one."""
        with self.lock:
            self.x, self.y = self.pose()
            cur = self.current()
            self.legs = []
            self.armed = None
            if cur is not None:
                d = math.hypot(cur.x1 - self.x, cur.y1 - self.y)
                self.node = cur.end_node if d < 1e-9 else None
                self.stopped_on = cur if self.node is None else None
                return cur
            return None

    def drive(self, start_node, edges, goal_id, keep_edge=None):
        """Replace the plan: to the route's start node if not there, then the edges.

        keep_edge: the edge the robot is on and keeps driving (a reroute along
        the same edge); its leg stays a full observation.
        """
        with self.lock:
            x, y = self.pose()
            cur = self.current()
            self.x, self.y = x, y
            self.legs = []
            self.goal_id = goal_id
            if keep_edge is not None and cur is not None and cur.edge is keep_edge:
                self.legs.append(cur)
            elif math.hypot(start_node.x - x, start_node.y - y) > 1e-9:
                if cur is not None and cur.end_node is start_node:
                    self.legs.append(cur)          # heading there already: keep the leg
                else:
                    length = math.hypot(start_node.x - x, start_node.y - y)
                    self.legs.append(Leg(None, x, y, start_node.x, start_node.y, start_node,
                                         length / self.speed, True))
            for e in edges:
                self.legs.append(Leg(e, e.start.x, e.start.y, e.end.x, e.end.y, e.end,
                                     self._leg_true_s(e.length, e), False))
            for lg in self.legs:
                if lg.goal_id is None:
                    lg.goal_id = goal_id
            if self.legs and self.legs[0].t0 is None:
                self._start_leg(time.monotonic())
            self.wake.set()

    def _start_leg(self, now):
        lg = self.legs[0]
        lg.t0 = now
        lg.t1 = now + lg.true_s * self.time_scale
        self.node = None
        self.stopped_on = None
        if self.armed is not None and lg.edge is not None and lg.edge.edgeid == self.armed[0] \
                and not lg.partial:
            _, d_s, after_m = self.armed
            self.armed = None
            self._arm(lg, d_s, after_m)

    def _drive(self):
        while True:
            with self.lock:
                wait = None
                if self.legs and self.legs[0].t0 is not None:
                    lg = self.legs[0]
                    now = time.monotonic()
                    if now >= lg.t1:
                        self.legs.pop(0)
                        self.x, self.y = lg.x1, lg.y1
                        self.node = lg.end_node
                        if lg.edge is not None and not lg.partial:
                            held = lg.held_until(lg.t1) / self.time_scale
                            emit({"event": "edge_done", "goal_id": lg.goal_id,
                                  "edge": lg.edge.edgeid, "start": lg.edge.start.nodeid,
                                  "end": lg.edge.end.nodeid, "true_s": lg.true_s + held,
                                  "wall_s": now - lg.t0, "held_s": round(held, 6)})
                        if self.legs:
                            self._start_leg(lg.t1)  # no gap: next leg starts at arrival
                        continue
                    wait = lg.t1 - now
            self.wake.wait(timeout=wait if wait is not None else 0.5)
            self.wake.clear()


# --------------------------------------------------------------------------
# Route server node
# --------------------------------------------------------------------------
QUERY_OPS = {"ReroutingService", "CollisionMonitor"}          # RouteOperationType::ON_QUERY
STATUS_CHANGE_OPS = {"AdjustSpeedLimit", "TimeMarker"}        # ON_STATUS_CHANGE
RESULT = ComputeAndTrackRoute.Result


class Interrupted(Exception):
    pass


class TrackerFailed(Exception):
    def __init__(self, code, msg):
        super().__init__(msg)
        self.code = code


def route_msg(stamp, edges, start_node, cost):
    m = RouteMsg()
    m.header.frame_id = ROUTE_FRAME
    m.header.stamp = stamp
    m.route_cost = float(cost)
    n = RouteNode()
    n.nodeid = start_node.nodeid
    n.position.x, n.position.y = start_node.x, start_node.y
    m.nodes.append(n)
    for e in edges:
        re_ = RouteEdge()
        re_.edgeid = e.edgeid
        re_.start.x, re_.start.y = e.start.x, e.start.y
        re_.end.x, re_.end.y = e.end.x, e.end.y
        m.edges.append(re_)
        n = RouteNode()
        n.nodeid = e.end.nodeid
        n.position.x, n.position.y = e.end.x, e.end.y
        m.nodes.append(n)
    return m


def _pose(x, y):
    p = PoseStamped()
    p.pose.position.x, p.pose.position.y = float(F32(x)), float(F32(y))
    return p


def interpolate(x0, y0, x1, y1, density, poses):
    x0, y0, x1, y1 = F32(x0), F32(y0), F32(x1), F32(y1)
    mag = F32(math.hypot(x1 - x0, y1 - y0))
    num = int(math.ceil(mag / density))
    if num < 1:
        return
    step = F32(mag / num)
    ux, uy = F32((x1 - x0) / mag), F32((y1 - y0) / mag)
    x, y = x0, y0
    poses.append(_pose(x, y))
    for _ in range(num - 1):
        x, y = F32(x + ux * step), F32(y + uy * step)
        poses.append(_pose(x, y))


def densify(stamp, edges, start_node, density, partial_from=None, partial_edge=None):
    """path_converter.cpp (smooth_corners off, its default)."""
    path = Path()
    path.header.frame_id = ROUTE_FRAME
    path.header.stamp = stamp
    poses = []
    if partial_edge is not None:
        interpolate(partial_from[0], partial_from[1], partial_edge.end.x, partial_edge.end.y,
                    density, poses)
    if edges:
        for e in edges:
            interpolate(e.start.x, e.start.y, e.end.x, e.end.y, density, poses)
        poses.append(_pose(edges[-1].end.x, edges[-1].end.y))
    else:
        poses.append(_pose(start_node.x, start_node.y))
    for i in range(len(poses) - 1):
        a, b = poses[i].pose.position, poses[i + 1].pose.position
        yaw = math.atan2(b.y - a.y, b.x - a.x)
        poses[i].pose.orientation.z, poses[i].pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    if edges:
        e = edges[-1]
        yaw = math.atan2(e.end.y - e.start.y, e.end.x - e.start.x)
        poses[-1].pose.orientation.z, poses[-1].pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    path.poses = poses
    return path


def normalized_dot(ax, ay, bx, by):
    ma, mb = math.hypot(ax, ay), math.hypot(bx, by)
    if ma < 1e-6 or mb < 1e-6:
        return 0.0
    return (ax * bx + ay * by) / (ma * mb)


class GoalState:
    def __init__(self, handle):
        self.handle = handle
        self.goal_id = uuid.UUID(bytes=bytes(handle.goal_id.uuid)).hex
        self.abort_requested = False
        self.reroute_requested = False
        self.operation_requested = False
        self.done = False


class HeaderExecutor(MultiThreadedExecutor):
    """Keeps each service request's header (rmw_service_info_t) for the callback."""

    def __init__(self, headers, **kw):
        super().__init__(**kw)
        self._headers = headers

    def _take_service(self, srv):
        try:
            with srv.handle:
                taken = srv.handle.service_take_request(srv.srv_type.Request)
        except Exception:
            return None
        request, header = taken
        if header is None:
            return None
        self._headers[id(request)] = header

        async def _execute():
            response = srv.callback(request, srv.srv_type.Response())
            srv.send_response(response, header)
        return _execute


class RouteServer:
    """The lifecycle-less equivalent of nav2_route::RouteServer for one graph."""

    def __init__(self, app):
        self.app = app
        a = app.args
        self.node = rclpy.create_node("route_server", namespace=app.ns)
        cb = ReentrantCallbackGroup()
        self.cb = cb
        self.active = None      # GoalState being executed
        self.pending = None     # handle waiting (preemption)
        self.preempt = False
        self.running = False
        self.lock = threading.RLock()
        # DynamicEdgesScorer service: relative name, as create_service(get_name() + "/" + ...)
        srv_name = "route_server/%s/adjust_edges" % a.scorer
        self.srv = self.node.create_service(DynamicEdges, srv_name, self._adjust_edges,
                                            callback_group=cb)
        self.action = ActionServer(
            self.node, ComputeAndTrackRoute, "compute_and_track_route",
            execute_callback=self._execute, goal_callback=self._goal_cb,
            handle_accepted_callback=self._accepted_cb, cancel_callback=self._cancel_cb,
            callback_group=cb)
        # path_converter.cpp also publishes each dense path on "plan" (depth 1)
        self.plan_pub = self.node.create_publisher(Path, "plan", 1)
        self.service_name = self.srv.service_name
        log("serving", self.service_name, "and", self.node.resolve_topic_name(
            "compute_and_track_route"))

    def _adjust_edges(self, request, response):
        hdr = self.app.headers.pop(id(request), None)
        sender = "unknown"
        if hdr is not None:
            # rclpy exposes the request's sequence number and source timestamp, not the
            # client's GUID; through the DDS bridge the client is the bridge anyway.
            rid = getattr(hdr, "request_id", hdr)
            sender = "dds:seq=%s,src_ts=%s" % (getattr(rid, "sequence_number", "?"),
                                               getattr(hdr, "source_timestamp", "?"))
        self.app.store.apply(request)
        self.app.accepted.append({"closed": [int(x) for x in request.closed_edges],
                                  "opened": [int(x) for x in request.opened_edges],
                                  "adjust": {str(int(ec.edgeid)): float(F32(ec.cost))
                                             for ec in request.adjust_edges},
                                  "sender": sender})
        emit({"event": "adjust_edges", "edges": len(request.adjust_edges),
              "closed": len(request.closed_edges), "opened": len(request.opened_edges),
              "sender": sender})
        response.success = True
        return response

    # -- action server callbacks (nav2_util::SimpleActionServer semantics) --
    def _goal_cb(self, goal):
        return GoalResponse.ACCEPT if not self.app.down else GoalResponse.REJECT

    def _cancel_cb(self, handle):
        return CancelResponse.ACCEPT

    def _accepted_cb(self, handle):
        with self.lock:
            if self.running:
                if self.pending is not None:     # the pending slot is replaced
                    self.pending.abort()
                self.pending = handle
                self.preempt = True
                return
            self.running = True
        handle.execute()

    def destroy(self):
        try:
            self.action.destroy()
        except Exception as e:
            log("action destroy:", e)
        self.node.destroy_node()

    # -- processRouteRequest + trackRoute -------------------------------------
    def _execute(self, handle):
        gs = GoalState(handle)
        with self.lock:
            self.active = gs
        handed_over = False
        try:
            result, handed_over = self._process(gs)
            return result
        finally:
            gs.done = True
            with self.lock:
                if self.active is gs:
                    self.active = None
                if not handed_over:
                    if self.pending is not None:
                        p, self.pending, self.preempt = self.pending, None, False
                        p.execute()
                    else:
                        self.running = False

    def _process(self, gs):
        """RouteServer::processRouteRequest for ComputeAndTrackRoute. -> (result, handed_over)"""
        app = self.app
        handle = gs.handle
        goal = handle.request
        result = RESULT()
        t_start = time.monotonic()
        rerouting = {"start_id": None, "start_pose": None, "curr_edge": None, "first": True}
        try:
            while rclpy.ok():
                if handle.is_cancel_requested:
                    raise Interrupted("cancel")
                with self.lock:
                    newh = None
                    if self.preempt:
                        newh, self.pending, self.preempt = self.pending, None, False
                if newh is not None:
                    # accept_pending_goal(): the current goal is aborted, the new one runs on
                    gs.done = True
                    handle.abort()
                    emit({"event": "goal_done", "goal_id": gs.goal_id, "status": "aborted",
                          "reason": "preempted", **app.robot_at_fields()})
                    newh.execute()
                    return result, True
                edges, costs, cost, start_node, partial = self._find_route(goal, rerouting, gs)
                emit({"event": "route", "goal_id": gs.goal_id,
                      "nodes": [start_node.nodeid] + [e.end.nodeid for e in edges],
                      "edges": [e.edgeid for e in edges], "cost": float(cost),
                      "edge_costs": costs, "rerouted": not rerouting["first_route"],
                      "continuing_edge": rerouting["curr_edge"].edgeid
                      if rerouting["curr_edge"] is not None else None})
                outcome = self._track(gs, edges, start_node, cost, rerouting, partial)
                if outcome == "completed":
                    dt = time.monotonic() - t_start
                    result.execution_duration.sec = int(dt)
                    result.execution_duration.nanosec = int((dt % 1) * 1e9)
                    gs.done = True
                    handle.succeed()
                    emit({"event": "goal_done", "goal_id": gs.goal_id, "status": "succeeded",
                          "at": edges[-1].end.nodeid if edges else start_node.nodeid,
                          "at_kind": "node"})
                    return result, False
                # interrupted: reroute or preempt -> loop
            raise Interrupted("shutdown")
        except Interrupted:
            app.robot.stop()
            gs.done = True
            if handle.is_cancel_requested:
                handle.canceled()
                status = "canceled"
            else:
                handle.abort()
                status = "aborted"
            emit({"event": "goal_done", "goal_id": gs.goal_id, "status": status,
                  **app.robot_at_fields()})
        except (TrackerFailed, NoValidRoute) as e:
            app.robot.stop()
            result.error_code = e.code if isinstance(e, TrackerFailed) else RESULT.NO_VALID_ROUTE
            result.error_msg = str(e)
            gs.done = True
            handle.abort()
            emit({"event": "goal_done", "goal_id": gs.goal_id, "status": "aborted",
                  "reason": str(e), **app.robot_at_fields()})
        return result, False

    def _find_route(self, goal, rerouting, gs):
        """RouteServer::findRoute + GoalIntentExtractor::pruneStartandGoal (use_poses=false)."""
        g, app = self.app.graph, self.app
        try:
            start = g.by_id[goal.start_id]
            goal_node = g.by_id[goal.goal_id]
        except KeyError:
            raise TrackerFailed(RESULT.INDETERMINANT_NODES_ON_GRAPH, "unknown start or goal id")
        first = rerouting["first"]
        start_pose = (start.x, start.y)
        if rerouting["start_id"] is not None:
            start = g.by_id[rerouting["start_id"]]
            start_pose = rerouting["start_pose"]
        edges, costs, cost = app.planner.find(start, goal_node)
        last_curr = rerouting["curr_edge"]
        rerouting["curr_edge"] = None
        rerouting["first"] = False
        rerouting["first_route"] = first
        partial = None
        if edges and not first:   # use_poses=false: only rerouted routes are pruned
            f, n = edges[0].start, edges[0].end
            vrx, vry = n.x - f.x, n.y - f.y
            vpx, vpy = start_pose[0] - f.x, start_pose[1] - f.y
            dot = normalized_dot(vrx, vry, vpx, vpy)
            cx, cy = closest_point(start_pose, (f.x, f.y), (n.x, n.y))
            if dot > 1e-4 and math.hypot(vpx, vpy) > a_min_start(app) and \
                    math.hypot(cx - start_pose[0], cy - start_pose[1]) <= a_max_edge(app):
                if last_curr is not None and last_curr.edgeid == edges[0].edgeid:
                    rerouting["curr_edge"] = edges[0]
                    partial = (cx, cy)
                cost = F32(cost - F32(costs[0]))
                edges, costs = edges[1:], costs[1:]
                return edges, costs, cost, n, partial
        return edges, costs, cost, start, partial

    def _feedback(self, gs, rerouted, nxt, last, edge, ops, route, path):
        fb = ComputeAndTrackRoute.Feedback()
        fb.route, fb.path = route, path
        fb.rerouted = rerouted
        fb.next_node_id, fb.last_node_id, fb.current_edge_id = nxt, last, edge
        fb.operations_triggered = list(ops)
        stamp_ns = time.time_ns()
        gs.handle.publish_feedback(fb)
        self.app.feedback_count += 1
        goal_hex = gs.goal_id
        ids = (goal_hex, bool(rerouted), nxt, last, edge)
        if ids != getattr(self, "_last_feedback_ids", None):
            # One event per change of ids (not per repeat): when it was published.
            self._last_feedback_ids = ids
            emit({"event": "feedback", "goal_id": goal_hex, "rerouted": bool(rerouted), "next": nxt,
                  "last": last, "edge": edge, "stamp_ns": stamp_ns})

    def _track(self, gs, edges, start_node, cost, rerouting, partial):
        app, a = self.app, self.app.args
        stamp = self.node.get_clock().now().to_msg()
        route = route_msg(stamp, edges, start_node, cost)
        path = densify(stamp, edges, start_node, a.path_density,
                       partial_from=partial, partial_edge=rerouting["curr_edge"])
        self.plan_pub.publish(path)
        # the robot follows the route (or continues its current edge when kept)
        app.robot.drive(start_node, edges, gs.goal_id, keep_edge=rerouting["curr_edge"])
        st = {"next": start_node, "last": None, "edge": None, "idx": -1, "within": False}
        if rerouting["curr_edge"] is not None:
            st["edge"] = rerouting["curr_edge"]
            st["last"] = st["edge"].start
            self._feedback(gs, True, start_node.nodeid, st["last"].nodeid, st["edge"].edgeid,
                           [], route, path)
        else:
            self._feedback(gs, True, start_node.nodeid, 0, 0, [], route, path)
        period = 1.0 / a.tracker_rate
        next_tick = time.monotonic()
        while rclpy.ok():
            if gs.handle.is_cancel_requested:
                raise Interrupted("cancel")
            with self.lock:
                if self.preempt:
                    return "interrupted"
            if gs.abort_requested:
                raise TrackerFailed(RESULT.OPERATION_FAILED, "abort requested by the test")
            x, y = app.robot.pose()
            status_change = completed = False
            if self._node_achieved(x, y, st, edges, rerouting):
                status_change = True
                st["within"] = False
                st["last"] = st["next"]
                st["idx"] += 1
                if st["idx"] < len(edges):
                    st["edge"] = edges[st["idx"]]
                    st["next"] = st["edge"].end
                else:
                    st["edge"], st["next"] = None, None
                    completed = True
            ops, reroute = self._operations(gs, status_change, st, edges, rerouting)
            if completed:
                self._feedback(gs, False, 0, st["last"].nodeid, 0, ops, route, path)
                return "completed"
            if (status_change or ops) and st["edge"] is not None:
                self._feedback(gs, False, st["next"].nodeid, st["last"].nodeid,
                               st["edge"].edgeid, ops, route, path)
            if reroute:
                if st["last"] is not None:
                    rerouting["start_id"] = st["last"].nodeid
                    rerouting["start_pose"] = (x, y)
                else:
                    rerouting["start_id"] = None
                    rerouting["start_pose"] = None
                rerouting["curr_edge"] = st["edge"]
                log("Rerouting requested by route tracking operations!")
                return "interrupted"
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))
        raise Interrupted("shutdown")

    def _operations(self, gs, status_change, st, edges, rerouting):
        """OperationsManager::process: names of operations 'triggered' this tick."""
        a = self.app.args
        ops, reroute = [], False
        if status_change:
            node = st["last"]
            entered = st["edge"]
            exited = edges[st["idx"] - 1] if st["idx"] > 0 else None
            if st["idx"] == 0 and rerouting["curr_edge"] is not None:
                exited = rerouting["curr_edge"]
            for obj, trig in ((node, "NODE"), (entered, "ON_ENTER"), (exited, "ON_EXIT")):
                if obj is None:
                    continue
                for typ, t in obj.operations:
                    if t == trig:
                        ops.append(typ)
            ops += [o for o in a.operations if o not in QUERY_OPS]
        ops += [o for o in a.operations if o in QUERY_OPS]
        if gs.operation_requested:
            gs.operation_requested = False
            ops.append(a.operation_name)
        if gs.reroute_requested:
            gs.reroute_requested = False
            reroute = True
        return ops, reroute

    def _node_achieved(self, x, y, st, edges, rerouting):
        """RouteTracker::nodeAchieved."""
        a = self.app.args
        nxt = st["next"]
        dx, dy = nxt.x - x, nxt.y - y
        dist = math.hypot(dx, dy)
        boundary = (st["idx"] == len(edges) - 1) or (st["idx"] == -1 and st["edge"] is None)
        in_radius = dist <= (a.boundary_radius_to_achieve_node if boundary
                             else a.radius_to_achieve_node)
        if dist < 1e-4 or (not in_radius and st["within"]):
            return True
        st["within"] = in_radius
        if boundary:
            return st["within"]
        if st["within"]:
            last = st["edge"].start
            nx_, ny_ = nxt.x - last.x, nxt.y - last.y
            n_mag = math.hypot(nx_, ny_)
            fut = edges[st["idx"] + 1].end
            mx, my = fut.x - nxt.x, fut.y - nxt.y
            m_mag = math.hypot(mx, my)
            if n_mag < 1e-6 or m_mag < 1e-6:
                return True
            bx, by = nx_ * m_mag + mx * n_mag, ny_ * m_mag + my * n_mag
            return normalized_dot(bx, by, dx, dy) <= 0
        return False


def closest_point(p, a, b):
    vx, vy = b[0] - a[0], b[1] - a[1]
    L2 = vx * vx + vy * vy
    if L2 <= 0:
        return a
    t = max(0.0, min(1.0, ((p[0] - a[0]) * vx + (p[1] - a[1]) * vy) / L2))
    return a[0] + t * vx, a[1] + t * vy


def a_min_start(app):
    return app.args.min_prune_dist_from_start


def a_max_edge(app):
    return app.args.max_prune_dist_from_edge


# --------------------------------------------------------------------------
# The application: control interface
# --------------------------------------------------------------------------
class App:
    def __init__(self, args):
        self.args = args
        self.ns = args.namespace if args.namespace.startswith("/") else "/" + args.namespace
        self.graph = Graph(args.graph)
        self.store = DynamicEdgesStore()
        self.planner = Planner(self.graph, self.store, args.distance_weight)
        start = self.graph.by_id[args.start_node] if args.start_node is not None \
            else self.graph.nodes[0]
        self.robot = Robot(self.graph, start, args.speed, args.time_scale)
        self.accepted = []
        self.headers = {}
        self.down = False
        self.feedback_count = 0
        self.goal_handles = {}
        rclpy.init()
        self.executor = HeaderExecutor(self.headers, num_threads=6)
        self.server = RouteServer(self)
        self.executor.add_node(self.server.node)
        self.nav = rclpy.create_node("knowmesh_navigator", namespace=self.ns)
        self.client = ActionClient(self.nav, ComputeAndTrackRoute, "compute_and_track_route",
                                   callback_group=ReentrantCallbackGroup())
        self.executor.add_node(self.nav)
        # The robot's base: nav_msgs/Odometry on <ns>/odom (Nav2's odom_topic default),
        # stamped with the ROS clock at each sample, at --odom-rate scripted Hz (0: none).
        self.base = None
        if args.odom_rate > 0:
            self.base = rclpy.create_node("base_controller", namespace=self.ns)
            self.odom_pub = self.base.create_publisher(Odometry, "odom", 10)
            self.base.create_timer(args.time_scale / args.odom_rate, self._odom)
            self.executor.add_node(self.base)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        self.zsession = None
        self.bridge = None
        if args.connect or args.listen:
            self._start_bridge()
            self._open_zenoh()

    def _start_bridge(self):
        """Start the DDS bridge where the fake would put its own zenoh session."""
        a = self.args
        path = a.bridge
        if not path or path == "none":
            return
        if not os.path.exists(path):
            log("bridge binary %s not found: not starting one (use --bridge)" % path)
            return
        import subprocess
        argv = [path, "--domain", os.environ.get("ROS_DOMAIN_ID", "0"), "--localhost-only",
                "--namespace", a.bridge_namespace]
        for ep in a.listen:
            argv += ["--listen", ep]
        for ep in a.connect:
            argv += ["--connect", ep]
        if not a.listen:
            # nothing to listen on given: let the bridge pick a free loopback port
            argv += ["--listen", "tcp/127.0.0.1:0"]
        log("starting bridge:", " ".join(argv))
        def die_with_us():   # Linux: the bridge gets SIGTERM when this process dies
            try:
                import ctypes
                import signal
                ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
            except Exception:
                pass
        self.bridge = subprocess.Popen(argv, stdout=sys.stderr, stderr=sys.stderr,
                                       stdin=subprocess.DEVNULL, preexec_fn=die_with_us)
        if a.wait_bridge <= 0:
            a.wait_bridge = 20.0
        # our own session reaches the bridge where knowmesh will: its listen endpoint,
        # else the router both connect to
        self._zenoh_endpoints = list(a.listen) or list(a.connect)
        time.sleep(0.3)

    def _open_zenoh(self):
        try:
            import zenoh
        except ImportError:
            log("eclipse-zenoh not installed: `graph` reports no tokens")
            return
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.args.zenoh_mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.bridge is not None:
            # the bridge holds the listen endpoints: connect to them (or to the same router)
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("connect/endpoints", json.dumps(self._zenoh_endpoints))
        else:
            if self.args.connect:
                conf.insert_json5("connect/endpoints", json.dumps(self.args.connect))
            if self.args.listen:
                conf.insert_json5("listen/endpoints", json.dumps(self.args.listen))
        for _ in range(50):
            try:
                self.zsession = zenoh.open(conf)
                break
            except Exception as e:   # the bridge may still be starting
                err = e
                time.sleep(0.2)
        else:
            raise err

    def zenoh_tokens(self, timeout=1.0):
        if self.zsession is None:
            return []
        # '@'-chunks are verbatim in zenoh key expressions: `**` does not cross them, so the
        # bridge's tokens (@/<zid>/@ros2_lv/...) and rmw_zenoh's (@ros2_lv/...) are asked apart.
        keys = []
        for sel in ("@/*/@ros2_lv/**", "@ros2_lv/**"):
            for reply in self.zsession.liveliness().get(sel, timeout=timeout):
                try:
                    keys.append(str(reply.ok.key_expr))
                except Exception:
                    pass
        return sorted(set(keys))

    def wait_bridge(self, timeout):
        """Wait until the bridge's SS token for our service is on zenoh."""
        if self.zsession is None:
            return True
        want = self.server.service_name.lstrip("/")
        if self.args.bridge_namespace not in ("", "/"):
            want = self.args.bridge_namespace.strip("/") + "/" + want
        want = want.replace("/", "§")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any("/@ros2_lv/SS/" + want + "/" in k for k in self.zenoh_tokens(0.5)):
                return True
            time.sleep(0.2)
        return False

    def _odom(self):
        stamp = self.base.get_clock().now()
        vx, wz = self.robot.twist(time.monotonic())
        x, y = self.robot.pose()
        m = Odometry()
        m.header.stamp = stamp.to_msg()
        m.header.frame_id = "odom"
        m.child_frame_id = "base_link"
        m.pose.pose.position.x, m.pose.pose.position.y = float(x), float(y)
        m.pose.pose.orientation.w = 1.0
        m.twist.twist.linear.x = float(vx)
        m.twist.twist.angular.z = float(wz)
        self.odom_pub.publish(m)

    def robot_at_fields(self):
        cur = self.robot.current() or self.robot.stopped_on
        n = self.robot.node
        if n is not None and self.robot.current() is None:
            return {"at": n.nodeid, "at_kind": "node"}
        if cur is not None and cur.edge is not None:
            return {"at": cur.edge.edgeid, "at_kind": "edge"}
        return {"at": None, "at_kind": "free"}

    def robot_node_for_goal(self):
        """Start id of a new goal: the node the robot is at, or the one it is driving to
        (when stopped mid-edge: that edge's end node, which it then drives on to)."""
        cur = self.robot.current() or self.robot.stopped_on
        if self.robot.node is not None and self.robot.current() is None:
            return self.robot.node
        if cur is not None:
            return cur.end_node
        x, y = self.robot.pose()
        return min(self.graph.nodes, key=lambda n: math.hypot(n.x - x, n.y - y))

    # ---------------------------------------------------------------------
    def handle(self, cmd):
        c = cmd.get("cmd")
        srv = self.server
        if c == "navigate":
            goal_node = self.graph.by_id.get(int(cmd["goal"]))
            if goal_node is None:
                return emit({"event": "error", "cmd": c, "reason": "unknown node"})
            if self.down:
                return emit({"event": "error", "cmd": c, "reason": "route server is down"})
            if not self.client.wait_for_server(timeout_sec=5.0):
                return emit({"event": "error", "cmd": c, "reason": "no action server"})
            g = ComputeAndTrackRoute.Goal()
            start = self.robot_node_for_goal()
            g.start_id, g.goal_id = start.nodeid, goal_node.nodeid
            g.use_start, g.use_poses = False, False
            gid = uuid.uuid4()
            fut = self.client.send_goal_async(g, goal_uuid=UUID(uuid=list(gid.bytes)))
            self.goal_handles[gid.hex] = fut
            emit({"event": "ok", "cmd": c, "goal_id": gid.hex, "start": start.nodeid})
        elif c in ("cancel", "abort", "operation", "reroute"):
            with srv.lock:
                gs = srv.active
            if gs is None or gs.done:
                return emit({"event": "error", "cmd": c, "reason": "no active goal"})
            if c == "cancel":
                fut = self.goal_handles.get(gs.goal_id)
                handle = fut.result() if fut is not None and fut.done() else None
                if handle is None:
                    return emit({"event": "error", "cmd": c, "reason": "goal not acknowledged"})
                handle.cancel_goal_async()     # a real CancelGoal request
            elif c == "abort":
                gs.abort_requested = True
            elif c == "operation":
                gs.operation_requested = True
            else:
                gs.reroute_requested = True
            emit({"event": "ok", "cmd": c, "goal_id": gs.goal_id})
        elif c == "set_factor":
            self.robot.factors[int(cmd["edge"])] = float(cmd["factor"])
            emit({"event": "ok", "cmd": c})
        elif c == "hold":
            d = float(cmd["s"])
            if not (d >= 0 and math.isfinite(d)):
                return emit({"event": "error", "cmd": c, "reason": "s must be >= 0"})
            edge = cmd.get("edge")
            if edge is not None and not any(e.edgeid == int(edge) for e in self.graph.edges):
                return emit({"event": "error", "cmd": c, "reason": "unknown edge"})
            r = self.robot.hold(d, None if edge is None else int(edge), float(cmd.get("after_m", 0.0)))
            if r is None:
                return emit({"event": "error", "cmd": c, "reason": "the robot is not driving "
                             "(or the edge is not on its path)"})
            emit({"event": "ok", "cmd": c, "s": d, **r})
        elif c == "costs":
            with self.store.lock:
                costs = {str(k): v for k, v in sorted(self.store.penalties.items())}
                closed = sorted(self.store.closed)
            emit({"event": "ok", "cmd": c, "costs": costs, "closed": closed,
                  "requests": len(self.accepted), "rejected": 0,
                  "feedback_published": self.feedback_count})
        elif c == "restart":
            down = float(cmd.get("down_s", 1.0))
            self.restart(down)
            emit({"event": "ok", "cmd": c})
        elif c == "graph":
            names = self.nav.get_node_names_and_namespaces()
            emit({"event": "ok", "cmd": c, "tokens": self.zenoh_tokens(),
                  "ros_nodes": sorted("%s/%s" % (ns.rstrip("/"), n) for n, ns in names),
                  "ros_services": sorted(n for n, _ in self.nav.get_service_names_and_types()),
                  "ros_topics": sorted(n for n, _ in self.nav.get_topic_names_and_types())})
        elif c == "quit":
            emit({"event": "ok", "cmd": c})
            self.shutdown()
            os._exit(0)
        else:
            emit({"event": "error", "cmd": c, "reason": "unknown command"})

    def restart(self, down_s):
        """The route server goes away (node destroyed, costs forgotten) and comes back."""
        srv = self.server
        self.down = True
        with srv.lock:
            gs = srv.active
        if gs is not None and not gs.done:
            gs.abort_requested = True
            for _ in range(100):
                if gs.done:
                    break
                time.sleep(0.02)
        self.executor.remove_node(srv.node)
        srv.destroy()
        self.store.clear()

        def back():
            time.sleep(down_s)
            self.server = RouteServer(self)
            self.executor.add_node(self.server.node)
            self.down = False
            self.wait_bridge(self.args.wait_bridge)
            emit({"event": "ready", "restarted": True})

        threading.Thread(target=back, daemon=True).start()

    def shutdown(self):
        try:
            if self.zsession is not None:
                self.zsession.close()
            if self.bridge is not None and self.bridge.poll() is None:
                self.bridge.terminate()      # the one process we started, by its handle
                try:
                    self.bridge.wait(timeout=5)
                except Exception:
                    self.bridge.kill()
            self.executor.shutdown(timeout_sec=1.0)
            rclpy.try_shutdown()
        except Exception:
            pass


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--graph", required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--zenoh-mode", default="peer", choices=["peer", "client"])
    p.add_argument("--namespace", default="/")
    p.add_argument("--domain", type=int, default=None)
    p.add_argument("--scorer", default="KnowmeshTime")
    p.add_argument("--wire", default="ros2dds")
    p.add_argument("--bridge-namespace", default="/")
    p.add_argument("--type-hash-override", default=None)
    p.add_argument("--start-node", type=int, default=None)
    p.add_argument("--speed", type=float, default=0.5)
    p.add_argument("--time-scale", type=float, default=0.05)
    p.add_argument("--distance-weight", type=float, default=0.0)
    p.add_argument("--odom-rate", type=float, default=20.0,
                   help="nav_msgs/Odometry on <ns>/odom, scripted Hz (0: none)")
    # Nav2 route server parameters (their Nav2 defaults)
    p.add_argument("--tracker-rate", type=float, default=50.0, help="tracker_update_rate (wall Hz)")
    p.add_argument("--radius-to-achieve-node", type=float, default=2.0)
    p.add_argument("--boundary-radius-to-achieve-node", type=float, default=1.0)
    p.add_argument("--path-density", type=float, default=0.05)
    p.add_argument("--min-prune-dist-from-start", type=float, default=0.10)
    p.add_argument("--max-prune-dist-from-edge", type=float, default=8.0)
    p.add_argument("--operations", default="AdjustSpeedLimit,ReroutingService",
                   help="route operations loaded (Nav2's default); '' for none")
    p.add_argument("--operation-name", default="TriggerEvent",
                   help="name reported by the `operation` command when nothing else triggers")
    p.add_argument("--wait-bridge", type=float, default=0.0,
                   help="seconds to wait, before `ready`, for the bridge's token of our service "
                        "(20 when this process starts the bridge)")
    p.add_argument("--bridge", default=os.environ.get(
        "KNOWMESH_ROS2_BRIDGE", "/root/.cache/knowmesh-ci/target-bridge/release/"
        "knowmesh-ros2dds-bridge"),
        help="DDS bridge binary started when --connect/--listen are given ('none': don't; "
             "then start one yourself)")
    a = p.parse_args(argv)
    a.operations = [o for o in a.operations.split(",") if o]
    return a


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.wire != "ros2dds":
        sys.exit("route_server_node.py: --wire %s: this stand-in is reached through the DDS "
                 "bridge only (ros2dds)" % args.wire)
    if args.type_hash_override:
        sys.exit("route_server_node.py: --type-hash-override: a real node speaks the hash of "
                 "its generated type support only")
    app = App(args)

    def on_signal(signum, frame):
        app.shutdown()
        os._exit(0)
    import signal
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.wait_bridge > 0 and not app.wait_bridge(args.wait_bridge):
        log("bridge did not announce %s within %.1fs" % (app.server.service_name,
                                                          args.wait_bridge))
    emit({"event": "ready", "service": app.server.service_name,
          "action": app.server.node.resolve_topic_name("compute_and_track_route"),
          "domain": int(os.environ.get("ROS_DOMAIN_ID", "0"))})
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        try:
            cmd = json.loads(line)
        except ValueError as e:
            emit({"event": "error", "cmd": None, "reason": "bad json: %s" % e})
            continue
        try:
            app.handle(cmd)
        except Exception as e:  # report, keep serving
            emit({"event": "error", "cmd": cmd.get("cmd"), "reason": repr(e)})
    app.shutdown()
    os._exit(0)


if __name__ == "__main__":
    main()
