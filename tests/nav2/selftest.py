#!/usr/bin/env python3
"""Self-test of fake_route_server.py with a small independent client (rosbags + zenoh).

Run: python selftest.py        (exit code 0 on success)

The client does not import the fake: it builds its own keys, attachments and
CDR from the facts in WIRE.md (hashes hard-coded there, cross-checked against
rmw_zenoh's design.md examples), so that a slip in the fake shows up here.
"""

import json
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback

import numpy as np
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

HERE = os.path.dirname(os.path.abspath(__file__))
FAKE = os.path.join(HERE, "fake_route_server.py")
GRAPH = os.path.join(HERE, "selftest_graph.geojson")
AWS = "/work/shared/data/nav2/aws_graph.geojson"

H_DYN = "RIHS01_857b6e430a2aa89345e2b8bddc0a4956c425d526218ae43e636577de465da316"
H_FB = "RIHS01_b3fb06cc9ea9a2855e2a74b02752235e6a609a5539a74dea28ae0cc5abd8e0af"
H_STATUS = "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e"
H_ODOM = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
WRONG = "RIHS01_" + "0" * 64

SPEED = 0.5
TS = 0.005          # wall seconds per scripted second (200x)

# ---------------------------------------------------------------- client types
ts = get_typestore(Stores.ROS2_KILTED)
_defs = {}
for n, t in {
    "nav2_msgs/msg/EdgeCost": "uint16 edgeid\nfloat32 cost\n",
    "nav2_msgs/msg/DynamicEdges_Request": "uint16[] closed_edges\nuint16[] opened_edges\nnav2_msgs/EdgeCost[] adjust_edges\n",
    "nav2_msgs/msg/DynamicEdges_Response": "bool success\n",
    "nav2_msgs/msg/RouteNode": "uint16 nodeid\ngeometry_msgs/Point position\n",
    "nav2_msgs/msg/RouteEdge": "uint16 edgeid\ngeometry_msgs/Point start\ngeometry_msgs/Point end\n",
    "nav2_msgs/msg/Route": "std_msgs/Header header\nfloat32 route_cost\nnav2_msgs/RouteNode[] nodes\nnav2_msgs/RouteEdge[] edges\n",
    "nav2_msgs/msg/CATR_Feedback": ("uint16 last_node_id\nuint16 next_node_id\nuint16 current_edge_id\n"
                                    "nav2_msgs/Route route\nnav_msgs/Path path\nstring[] operations_triggered\nbool rerouted\n"),
    "nav2_msgs/msg/CATR_FeedbackMessage": "unique_identifier_msgs/UUID goal_id\nnav2_msgs/CATR_Feedback feedback\n",
    "nav2_msgs/msg/CATR_Goal": ("uint16 start_id\ngeometry_msgs/PoseStamped start\nuint16 goal_id\n"
                                "geometry_msgs/PoseStamped goal\nbool use_start\nbool use_poses\n"),
    "nav2_msgs/msg/CATR_Result": "builtin_interfaces/Duration execution_duration\nuint16 error_code\nstring error_msg\n",
    "nav2_msgs/msg/CATR_SendGoal_Request": "unique_identifier_msgs/UUID goal_id\nnav2_msgs/CATR_Goal goal\n",
    "nav2_msgs/msg/CATR_SendGoal_Response": "bool accepted\nbuiltin_interfaces/Time stamp\n",
    "nav2_msgs/msg/CATR_GetResult_Request": "unique_identifier_msgs/UUID goal_id\n",
    "nav2_msgs/msg/CATR_GetResult_Response": "int8 status\nnav2_msgs/CATR_Result result\n",
    "action_msgs/msg/CancelGoal_Request": "action_msgs/GoalInfo goal_info\n",
    "action_msgs/msg/CancelGoal_Response": "int8 return_code\naction_msgs/GoalInfo[] goals_canceling\n",
}.items():
    _defs.update(get_types_from_msg(t, n))
ts.register(_defs)
H_SEND = "RIHS01_af46f107a68d679c6cb9a8414b6c09ba949d94543fb0b45c2b42f51b1286ef2e"
H_RESULT = "RIHS01_1a57ea4152008bf2688a017c7b4ff809370c46ec22f6696a55ddbfe40ae59714"
H_CANCEL = "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a"


def cdr_req(closed=(), opened=(), adjust=()):
    T = ts.types
    m = T["nav2_msgs/msg/DynamicEdges_Request"](
        closed_edges=np.array(closed, dtype=np.uint16), opened_edges=np.array(opened, dtype=np.uint16),
        adjust_edges=[T["nav2_msgs/msg/EdgeCost"](edgeid=e, cost=c) for e, c in adjust])
    return bytes(ts.serialize_cdr(m, "nav2_msgs/msg/DynamicEdges_Request"))


def att(seq, gid, t_ns=None):
    return struct.pack("<qq", seq, t_ns if t_ns is not None else time.time_ns()) + b"\x10" + gid


def unatt(b):
    seq, t_ns = struct.unpack_from("<qq", b, 0)
    assert b[16] == 16, b.hex()
    return seq, t_ns, b[17:33]


# ---------------------------------------------------------------- harness
FAILS = []
PASSES = []


def check(cond, what):
    if cond:
        PASSES.append(what)
        print(f"  ok   {what}", flush=True)
    else:
        FAILS.append(what)
        print(f"  FAIL {what}", flush=True)
    return cond


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


class FakeProc:
    def __init__(self, *args, graph=GRAPH):
        self.port = free_port()
        cmd = [sys.executable, FAKE, "--graph", graph, "--listen", f"tcp/127.0.0.1:{self.port}",
               "--speed", str(SPEED), "--time-scale", str(TS),
               # no odometry unless a test asks (20 scripted Hz at 200x would be 4000 a second)
               "--odom-rate", "0"] + list(args)
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=open(os.path.join(os.environ.get("SELFTEST_LOGDIR", "/tmp"),
                                                           f"fake_{self.port}.log"), "w"),
                                  text=True, bufsize=1)
        self.events = queue.Queue()
        self.all = []
        self.backlog = []
        self.eof = False
        threading.Thread(target=self._read, daemon=True).start()
        self.ready = self.wait("ready", timeout=20)

    def _read(self):
        for line in self.p.stdout:
            try:
                ev = json.loads(line)
            except Exception:
                ev = {"event": "_garbage", "line": line}
            self.all.append(ev)
            self.events.put(ev)
        self.events.put({"event": "_eof"})

    def send(self, obj):
        self.p.stdin.write((obj if isinstance(obj, str) else json.dumps(obj)) + "\n")
        self.p.stdin.flush()

    def wait(self, event, timeout=10.0, pred=None, cmd=None):
        """First not yet consumed event matching; other events stay available."""
        end = time.time() + timeout
        while True:
            for i, ev in enumerate(self.backlog):
                if ev.get("event") == event and (cmd is None or ev.get("cmd") == cmd) and (pred is None or pred(ev)):
                    del self.backlog[i]
                    return ev
            if self.eof and event != "_eof":
                raise EOFError("fake exited")
            left = end - time.time()
            if left <= 0:
                raise TimeoutError(f"no {event} {cmd or ''} within {timeout}s")
            try:
                ev = self.events.get(timeout=min(left, 0.1))
            except queue.Empty:
                continue
            if ev.get("event") == "_eof":
                self.eof = True
            self.backlog.append(ev)

    def cmd(self, obj, timeout=10.0):
        self.send(obj)
        return self.wait_reply(obj.get("cmd"), timeout)

    def wait_reply(self, cmd, timeout=10.0):
        end = time.time() + timeout
        while True:
            try:
                return self.wait("ok", timeout=0.05, cmd=cmd)
            except TimeoutError:
                pass
            try:
                return self.wait("error", timeout=0.05, cmd=cmd)
            except TimeoutError:
                if time.time() > end:
                    raise

    def quit(self):
        try:
            self.send({"cmd": "quit"})
            return self.p.wait(timeout=10)
        except Exception:
            self.p.kill()
            return -1


def client_session(port):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("timestamping/enabled", "true")
    return zenoh.open(conf)


def get(sess, key, payload, attachment=None, timeout=3.0):
    replies = []
    kw = {}
    if attachment is not None:
        kw["attachment"] = attachment
    # rmw_zenoh clients ask complete queryables only; the bridge's are not complete
    # (route_service_srv.rs), so a client there asks all (as zenoh-bridge-ros2dds peers do).
    target = zenoh.QueryTarget.ALL_COMPLETE if "::dds_::" in key else zenoh.QueryTarget.ALL
    for r in sess.get(key, payload=payload, target=target,
                      consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout, **kw):
        if r.ok is not None:
            replies.append(r.ok)
    return replies


class Feedback:
    def __init__(self, sess, key, with_att):
        self.q = queue.Queue()
        self.with_att = with_att
        self.sub = sess.declare_subscriber(key, self._cb)

    def _cb(self, s):
        m = ts.deserialize_cdr(s.payload.to_bytes(), "nav2_msgs/msg/CATR_FeedbackMessage")
        a = s.attachment.to_bytes() if s.attachment is not None else None
        self.q.put((m, a))

    def take(self, timeout=5.0):
        return self.q.get(timeout=timeout)

    def drain(self):
        out = []
        while True:
            try:
                out.append(self.q.get_nowait())
            except queue.Empty:
                return out


def ids(m):
    f = m.feedback
    return (bool(f.rerouted), int(f.next_node_id), int(f.last_node_id), int(f.current_edge_id))


class Status:
    def __init__(self, sess, key, advanced=False):
        self.q = queue.Queue()
        if advanced:
            self.sub = zenoh.ext.declare_advanced_subscriber(
                sess, key, self._cb, history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True))
        else:
            self.sub = sess.declare_subscriber(key, self._cb)

    def _cb(self, s):
        m = ts.deserialize_cdr(s.payload.to_bytes(), "action_msgs/msg/GoalStatusArray")
        self.q.put([(bytes(x.goal_info.goal_id.uuid).hex(), int(x.status)) for x in m.status_list])

    def statuses_of(self, gid, timeout=5.0, until=None):
        seen = []
        end = time.time() + timeout
        while time.time() < end:
            try:
                lst = self.q.get(timeout=0.05)
            except queue.Empty:
                continue
            st = [s for g, s in lst if g == gid]
            if st and (not seen or seen[-1] != st[0]):
                seen.append(st[0])
            if until is not None and seen and seen[-1] == until:
                break
        return seen


# ---------------------------------------------------------------- tests
def keys(wire, ns="r1", bridge_ns=""):
    if wire == "rmw-zenoh":
        return {
            "adjust": f"0/{ns}/route_server/KnowmeshTime/adjust_edges/nav2_msgs::srv::dds_::DynamicEdges_/{H_DYN}",
            "feedback": f"0/{ns}/compute_and_track_route/_action/feedback/"
                        f"nav2_msgs::action::dds_::ComputeAndTrackRoute_FeedbackMessage_/{H_FB}",
            "status": f"0/{ns}/compute_and_track_route/_action/status/action_msgs::msg::dds_::GoalStatusArray_/{H_STATUS}",
        }
    pre = f"{bridge_ns}/" if bridge_ns else ""
    return {
        "adjust": f"{pre}{ns}/route_server/KnowmeshTime/adjust_edges",
        "feedback": f"{pre}{ns}/compute_and_track_route/_action/feedback",
        "status": f"{pre}{ns}/compute_and_track_route/_action/status",
    }


def test_wire(wire):
    print(f"== wire {wire}", flush=True)
    extra = ["--wire", wire, "--namespace", "/r1", "--start-node", "1"]
    bridge_ns = ""
    if wire == "ros2dds":
        bridge_ns = "bot"
        extra += ["--bridge-namespace", "/bot"]
    f = FakeProc(*extra)
    K = keys(wire, bridge_ns=bridge_ns)
    zid = f.ready["zid"]
    check(f.ready["service_key"] == K["adjust"], f"{wire}: service key {K['adjust']}")
    sess = client_session(f.port)
    time.sleep(0.5)
    gid = bytes(range(16))
    try:
        # ---- tokens
        toks = f.cmd({"cmd": "graph"})["tokens"]
        if wire == "rmw-zenoh":
            ss = (f"@ros2_lv/0/{zid}/0/6/SS/%/%r1/route_server/%r1%route_server%KnowmeshTime%adjust_edges/"
                  f"nav2_msgs::srv::dds_::DynamicEdges_/{H_DYN}/::,10:,:,:,,")
            check(ss in toks, "rmw-zenoh: SS token of adjust_edges with type hash and QoS")
            check(f"@ros2_lv/0/{zid}/0/0/NN/%/%r1/route_server" in toks, "rmw-zenoh: NN token")
            check(any("/MP/" in t and "%_action%status/action_msgs::msg::dds_::GoalStatusArray_/" + H_STATUS
                      + "/:1:,1:,:,:,," in t for t in toks), "rmw-zenoh: MP token of status, transient local depth 1")
            check(any("/MP/" in t and "%_action%feedback/" in t and H_FB in t for t in toks),
                  "rmw-zenoh: MP token of feedback")
        else:
            check(f"@/{zid}/@ros2_lv/SS/bot\u00a7r1\u00a7route_server\u00a7KnowmeshTime\u00a7adjust_edges/"
                  f"nav2_msgs\u00a7srv\u00a7DynamicEdges" in toks, "ros2dds: bridge SS token")
            check(f"@/{zid}/@ros2_lv/AS/bot\u00a7r1\u00a7compute_and_track_route/nav2_msgs\u00a7action\u00a7"
                  f"ComputeAndTrackRoute" in toks, "ros2dds: bridge AS token")
            check(f"@/{zid}/@ros2_lv" in toks, "ros2dds: bridge plugin token")
        # a token declared by the client shows up in `graph`
        mine = f"@ros2_lv/0/{sess.zid()}/0/0/NN/%/%r1/knowmesh_test"
        tok = sess.liveliness().declare_token(mine)
        time.sleep(0.3)
        check(mine in f.cmd({"cmd": "graph"})["tokens"], f"{wire}: graph reports the client's token")
        tok.undeclare()

        # ---- adjust_edges accepted
        a = att(1, gid) if wire == "rmw-zenoh" else None
        reps = get(sess, K["adjust"], cdr_req(adjust=[(10, 5.0), (12, 7.25)], closed=[18]), a)
        check(len(reps) == 1, f"{wire}: valid request answered once")
        if reps:
            r = ts.deserialize_cdr(reps[0].payload.to_bytes(), "nav2_msgs/msg/DynamicEdges_Response")
            check(r.success is True, f"{wire}: response success=true")
            check(str(reps[0].key_expr) == K["adjust"], f"{wire}: reply on the service key")
            if wire == "rmw-zenoh":
                ra = reps[0].attachment
                ok = ra is not None
                if ok:
                    seq, t_ns, rgid = unatt(ra.to_bytes())
                    ok = seq == 1 and rgid == gid and abs(t_ns - time.time_ns()) < 5e9
                check(ok, "rmw-zenoh: reply attachment echoes seq and gid, carries own timestamp")
            else:
                check(reps[0].attachment is None, "ros2dds: reply without attachment")
        ev = f.wait("adjust_edges")
        check(ev["edges"] == 2 and ev["closed"] == 1, f"{wire}: adjust_edges event")
        # overwrite, open
        reps = get(sess, K["adjust"], cdr_req(adjust=[(10, 6.5)], opened=[18]),
                   att(2, gid) if wire == "rmw-zenoh" else None)
        c = f.cmd({"cmd": "costs"})
        check(c["costs"] == {"10": 6.5, "12": 7.25} and c["closed"] == [] and c["requests"] == 2,
              f"{wire}: costs overwritten per edge id, edge reopened ({c['costs']}, {c['closed']})")

        # ---- rejected requests
        if wire == "rmw-zenoh":
            t0 = time.time()
            reps = get(sess, K["adjust"], cdr_req(adjust=[(10, 99.0)]), None, timeout=2.0)
            check(reps == [] and time.time() - t0 < 1.9, "rmw-zenoh: no attachment -> no reply (query finalized)")
            f.wait("request_rejected")
            reps = get(sess, K["adjust"], cdr_req(adjust=[(10, 99.0)]), b"\x01\x02\x03", timeout=2.0)
            check(reps == [], "rmw-zenoh: malformed attachment -> no reply")
            f.wait("request_rejected")
            reps = get(sess, K["adjust"], cdr_req(adjust=[(10, 99.0)]), att(-1, gid), timeout=2.0)
            check(reps == [], "rmw-zenoh: negative sequence number -> no reply")
            f.wait("request_rejected")
            c = f.cmd({"cmd": "costs"})
            check(c["rejected"] == 3 and c["costs"]["10"] == 6.5, "rmw-zenoh: rejected counted, costs unchanged")
            # wrong key (no type/hash) gets nothing
            reps = get(sess, "0/r1/route_server/KnowmeshTime/adjust_edges", cdr_req(), att(3, gid), timeout=1.0)
            check(reps == [], "rmw-zenoh: bare service name is not the key")
        else:
            reps = get(sess, K["adjust"], b"\x00\x01", None, timeout=2.0)
            check(reps == [], "ros2dds: invalid CDR (2 bytes) -> no reply")
            f.wait("request_rejected")
            c = f.cmd({"cmd": "costs"})
            check(c["rejected"] == 1, "ros2dds: rejected counted")

        # ---- navigate: feedback sequence (costs: 10=6.5, 12=7.25 -> 1-2-3 costs 13.75 < 1-4-3 = 0?)
        # make 1-4-3 expensive so 1-2-3 is chosen
        get(sess, K["adjust"], cdr_req(adjust=[(14, 50.0), (17, 50.0)]), att(4, gid) if wire == "rmw-zenoh" else None)
        f.wait("adjust_edges")
        fb = Feedback(sess, K["feedback"], wire == "rmw-zenoh")
        st = Status(sess, K["status"])
        time.sleep(0.3)
        nav = f.cmd({"cmd": "navigate", "goal": 3})
        gidx = nav["goal_id"]
        route = f.wait("route")
        check(route["edges"] == [10, 12] and route["nodes"] == [1, 2, 3], f"{wire}: route follows pushed costs")
        check(abs(route["cost"] - 13.75) < 1e-5 and route["edge_costs"] == [6.5, 7.25], f"{wire}: route cost is the sum")
        done = f.wait("goal_done", timeout=10)
        check(done["status"] == "succeeded" and done["at"] == 3, f"{wire}: goal succeeded at 3")
        eds = [f.wait("edge_done", timeout=5) for _ in range(2)]
        check([e["edge"] for e in eds] == [10, 12], f"{wire}: edge_done for 10 and 12")
        check(all(abs(e["true_s"] - 20.0) < 1e-3 for e in eds), f"{wire}: true_s = length/speed ({[e['true_s'] for e in eds]})")
        time.sleep(0.2)
        got = fb.drain()
        seq_ids = [ids(m) for m, _ in got]
        check(seq_ids == [(True, 1, 0, 0), (False, 2, 1, 10), (False, 3, 2, 12), (False, 0, 3, 0)],
              f"{wire}: feedback order start/node/node/complete {seq_ids}")
        if got:
            m0 = got[0][0]
            check(bytes(m0.goal_id.uuid).hex() == gidx, f"{wire}: feedback goal_id")
            check(len(m0.feedback.path.poses) > 100 and [int(n.nodeid) for n in m0.feedback.route.nodes] == [1, 2, 3]
                  and [int(e.edgeid) for e in m0.feedback.route.edges] == [10, 12],
                  f"{wire}: feedback carries route and dense path ({len(m0.feedback.path.poses)} poses)")
            # node 3 has a NODE operation: it is reported with the node change (not a separate message)
            check(list(got[-1][0].feedback.operations_triggered) == ["OpenDoor"],
                  f"{wire}: graph NODE operation reported on the feedback reaching node 3")
        if wire == "rmw-zenoh" and got:
            atts = [unatt(a) for _, a in got]
            check([x[0] for x in atts] == [1, 2, 3, 4] and all(len(x[2]) == 16 for x in atts),
                  "rmw-zenoh: feedback attachments with sequence numbers 1.. and gid")
        elif got:
            check(all(a is None for _, a in got), "ros2dds: feedback without attachment")
        sts = st.statuses_of(gidx, timeout=1.0, until=4)
        check(sts == [2, 4], f"{wire}: status EXECUTING then SUCCEEDED ({sts})")
        late = Status(sess, K["status"], advanced=True)
        hist = []
        end = time.time() + 2.0
        while time.time() < end:
            try:
                hist.append(late.q.get(timeout=0.1))
            except queue.Empty:
                if hist:
                    break
        check(hist and any(g == gidx and s == 4 for g, s in hist[-1]),
              f"{wire}: late advanced subscriber gets cached status ({len(hist)} samples)")

        # ---- operation + cancel mid-edge (robot at 3 now; go back 3 -> 2 -> 1, slow first edge)
        f.cmd({"cmd": "set_factor", "edge": 13, "factor": 40})
        nav = f.cmd({"cmd": "navigate", "goal": 1})
        gidx = nav["goal_id"]
        f.wait("route", pred=lambda e: e["goal_id"] == gidx)
        time.sleep(0.5)
        f.cmd({"cmd": "operation"})
        time.sleep(0.2)
        r = f.cmd({"cmd": "cancel"})
        done = f.wait("goal_done", pred=lambda e: e["goal_id"] == gidx)
        check(done["status"] == "canceled" and done["at"] == 13 and done["at_kind"] == "edge",
              f"{wire}: cancel mid-edge -> canceled on edge 13 ({done})")
        time.sleep(0.3)
        got = [ids(m) + (tuple(m.feedback.operations_triggered),) for m, _ in fb.drain()]
        check(got == [(True, 3, 0, 0, ()), (False, 2, 3, 13, ("OpenDoor",)),
                      (False, 2, 3, 13, ("CollisionMonitor",))],
              f"{wire}: operation repeats feedback with unchanged ids, nothing after cancel ({got})")
        sts = st.statuses_of(gidx, timeout=1.0, until=5)
        check(sts == [2, 3, 5], f"{wire}: status EXECUTING, CANCELING, CANCELED ({sts})")
        check(not [e for e in f.all if e.get("event") == "edge_done" and e.get("edge") == 13],
              f"{wire}: interrupted edge is no edge_done")

        # ---- abort mid-edge: robot stopped on 13 (near 3): next start is node 3 again
        nav = f.cmd({"cmd": "navigate", "goal": 1})
        gidx = nav["goal_id"]
        f.wait("route", pred=lambda e: e["goal_id"] == gidx)
        time.sleep(0.3)
        f.cmd({"cmd": "abort"})
        done = f.wait("goal_done", pred=lambda e: e["goal_id"] == gidx)
        check(done["status"] == "aborted" and done["at_kind"] == "edge", f"{wire}: abort mid-edge ({done})")
        sts = st.statuses_of(gidx, timeout=1.0, until=6)
        check(sts == [2, 6], f"{wire}: status EXECUTING, ABORTED ({sts})")
        f.cmd({"cmd": "set_factor", "edge": 13, "factor": 1})
        g2 = f.cmd({"cmd": "navigate", "goal": 1})["goal_id"]
        f.wait("goal_done", timeout=10, pred=lambda e: e["goal_id"] == g2)
        f.wait("edge_done", timeout=10, pred=lambda e: e["goal_id"] == g2 and e["end"] == 1)
        fb.drain()

        # ---- reroute mid-edge along the same edge (robot at 1): 1 -> 3 via 10 (slow)
        f.cmd({"cmd": "set_factor", "edge": 10, "factor": 40})
        nav = f.cmd({"cmd": "navigate", "goal": 3})
        gidx = nav["goal_id"]
        f.wait("route", pred=lambda e: e["goal_id"] == gidx)
        time.sleep(0.5)
        f.cmd({"cmd": "reroute"})
        rr = f.wait("route", pred=lambda e: e["goal_id"] == gidx)
        check(rr.get("rerouted") and rr["edges"] == [12] and rr.get("pruned_edge") == 10,
              f"{wire}: reroute keeps the current edge (pruned) ({rr})")
        time.sleep(0.2)
        got = [ids(m) for m, _ in fb.drain()]
        check(got[:4] == [(True, 1, 0, 0), (False, 2, 1, 10), (False, 2, 1, 10), (True, 2, 1, 10)],
              f"{wire}: ReroutingService feedback, then rerouted feedback with the edge and its start node ({got[:4]})")
        f.cmd({"cmd": "set_factor", "edge": 10, "factor": 1})
        done = f.wait("goal_done", timeout=15, pred=lambda e: e["goal_id"] == gidx)
        e10 = [e for e in f.all if e.get("event") == "edge_done" and e.get("edge") == 10]
        check(done["status"] == "succeeded" and e10 and e10[-1]["true_s"] > 20.0,
              f"{wire}: the rerouted edge completes as one traversal ({e10[-1]['true_s'] if e10 else None})")
        f.wait("edge_done", pred=lambda e: e["edge"] == 12 and e["goal_id"] == gidx)

        # ---- overridable:false edge keeps its graph cost and ignores closures
        get(sess, K["adjust"], cdr_req(closed=[19], adjust=[(18, 1.0)]), att(9, gid) if wire == "rmw-zenoh" else None)
        f.wait("adjust_edges")
        g5 = f.cmd({"cmd": "navigate", "goal": 5})["goal_id"]
        f.wait("goal_done", timeout=10, pred=lambda e: e["goal_id"] == g5)
        f.wait("edge_done", timeout=10, pred=lambda e: e["goal_id"] == g5 and e["end"] == 5)
        g6 = f.cmd({"cmd": "navigate", "goal": 2})["goal_id"]
        r5 = f.wait("route", pred=lambda e: e["goal_id"] == g6)
        check(r5["edges"][0] == 19 and r5["edge_costs"][0] == 7.5,
              f"{wire}: overridable:false edge uses its cost, closure ignored ({r5})")
        f.wait("goal_done", timeout=10, pred=lambda e: e["goal_id"] == g6)

        # ---- restart: tokens go and come back, costs forgotten
        if wire == "rmw-zenoh":
            lv = []
            sub = sess.liveliness().declare_subscriber("@ros2_lv/**",
                                                       lambda s: lv.append((str(s.kind), str(s.key_expr))))
        else:
            lv = []
            sub = sess.liveliness().declare_subscriber("@/*/@ros2_lv/**",
                                                       lambda s: lv.append((str(s.kind), str(s.key_expr))))
        time.sleep(0.3)
        f.cmd({"cmd": "restart", "down_s": 1.0})
        time.sleep(0.4)
        c = f.cmd({"cmd": "costs"})
        check(c["costs"] == {} and c["closed"] == [] and c["server_up"] is False, f"{wire}: costs forgotten while down")
        reps = get(sess, K["adjust"], cdr_req(), att(10, gid) if wire == "rmw-zenoh" else None, timeout=1.0)
        check(reps == [], f"{wire}: no server while down")
        f.wait("ready", timeout=5)
        time.sleep(0.3)
        dels = [k for kind, k in lv if "DELETE" in kind and "adjust_edges" in k]
        puts = [k for kind, k in lv if "PUT" in kind and "adjust_edges" in k]
        check(dels and puts, f"{wire}: adjust_edges token disappeared and came back")
        reps = get(sess, K["adjust"], cdr_req(adjust=[(12, 1.0)]), att(11, gid) if wire == "rmw-zenoh" else None)
        check(len(reps) == 1, f"{wire}: answered again after restart")
        sub.undeclare()

        # ---- robustness
        f.send("this is not json")
        e = f.wait("error")
        check(e.get("cmd") is None and "bad json" in e["reason"], f"{wire}: bad JSON -> error event")
        e = f.cmd({"cmd": "navigate", "goal": 4242})
        check(e["event"] == "error", f"{wire}: unknown goal -> error")
        e = f.cmd({"cmd": "nope"})
        check(e["event"] == "error", f"{wire}: unknown command -> error")
    finally:
        sess.close()
        rc = f.quit()
        check(rc == 0, f"{wire}: quit -> exit 0")


def test_wrong_hash():
    print("== type hash override", flush=True)
    f = FakeProc("--namespace", "/r1", "--type-hash-override", WRONG)
    K = keys("rmw-zenoh")
    check(f.ready["service_key"].endswith("/" + WRONG), "override: key carries the wrong hash")
    sess = client_session(f.port)
    time.sleep(0.5)
    try:
        toks = f.cmd({"cmd": "graph"})["tokens"]
        check(any("adjust_edges/nav2_msgs::srv::dds_::DynamicEdges_/" + WRONG in t for t in toks),
              "override: SS token carries the wrong hash")
        reps = get(sess, K["adjust"], cdr_req(adjust=[(10, 1.0)]), att(1, bytes(16)), timeout=1.0)
        check(reps == [], "override: a request on the right key finds no server")
    finally:
        sess.close()
        f.quit()


def test_action_services():
    print("== action services (rmw-zenoh)", flush=True)
    f = FakeProc("--namespace", "/r1", "--start-node", "1")
    sess = client_session(f.port)
    time.sleep(0.5)
    T = ts.types
    base = "0/r1/compute_and_track_route/_action/"
    gid = bytes([7] * 16)
    try:
        uid = bytes(range(100, 116))
        U = T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(uid, dtype=np.uint8))
        PS = T["geometry_msgs/msg/PoseStamped"]
        empty = ts.deserialize_cdr(bytes(ts.serialize_cdr(PS(
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
            "geometry_msgs/msg/PoseStamped")), "geometry_msgs/msg/PoseStamped")
        goal = T["nav2_msgs/msg/CATR_Goal"](start_id=1, start=empty, goal_id=3, goal=empty, use_start=False, use_poses=False)
        req = bytes(ts.serialize_cdr(T["nav2_msgs/msg/CATR_SendGoal_Request"](goal_id=U, goal=goal),
                                     "nav2_msgs/msg/CATR_SendGoal_Request"))
        reps = get(sess, base + "send_goal/nav2_msgs::action::dds_::ComputeAndTrackRoute_SendGoal_/" + H_SEND, req, att(1, gid))
        ok = len(reps) == 1 and ts.deserialize_cdr(reps[0].payload.to_bytes(),
                                                    "nav2_msgs/msg/CATR_SendGoal_Response").accepted
        check(ok, "send_goal accepted")
        greq = bytes(ts.serialize_cdr(T["nav2_msgs/msg/CATR_GetResult_Request"](goal_id=U),
                                      "nav2_msgs/msg/CATR_GetResult_Request"))
        reps = get(sess, base + "get_result/nav2_msgs::action::dds_::ComputeAndTrackRoute_GetResult_/" + H_RESULT,
                   greq, att(2, gid), timeout=10.0)
        r = ts.deserialize_cdr(reps[0].payload.to_bytes(), "nav2_msgs/msg/CATR_GetResult_Response") if reps else None
        check(r is not None and r.status == 4 and r.result.error_code == 0, "get_result waits and returns SUCCEEDED")
        d = f.wait("goal_done")
        check(d["goal_id"] == uid.hex() and d["status"] == "succeeded", "send_goal goal ran to completion")
        info = T["action_msgs/msg/GoalInfo"](goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.full(16, 9, dtype=np.uint8)),
                                             stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0))
        creq = bytes(ts.serialize_cdr(T["action_msgs/msg/CancelGoal_Request"](goal_info=info),
                                      "action_msgs/msg/CancelGoal_Request"))
        reps = get(sess, base + "cancel_goal/action_msgs::srv::dds_::CancelGoal_/" + H_CANCEL, creq, att(3, gid))
        r = ts.deserialize_cdr(reps[0].payload.to_bytes(), "action_msgs/msg/CancelGoal_Response") if reps else None
        check(r is not None and r.return_code == 2 and len(r.goals_canceling) == 0, "cancel_goal of an unknown goal: ERROR_UNKNOWN_GOAL_ID")
    finally:
        sess.close()
        f.quit()


def wait_until(pred, timeout):
    """Polls pred until it holds or timeout (s) passes; returns it."""
    end = time.time() + timeout
    while not pred() and time.time() < end:
        time.sleep(0.02)
    return pred()


def test_odometry(wire):
    """The robot's nav_msgs/Odometry on <ns>/odom: its rate, stamps and twist, and a hold."""
    print(f"== odometry ({wire})", flush=True)
    rate, scale = 4.0, 0.05
    f = FakeProc("--wire", wire, "--namespace", "/r1", "--start-node", "1", "--odom-rate", str(rate),
                 "--time-scale", str(scale))
    key = (f"0/r1/odom/nav_msgs::msg::dds_::Odometry_/{H_ODOM}" if wire == "rmw-zenoh" else "r1/odom")
    sess = client_session(f.port)
    got = []

    def cb(smp):
        m = ts.deserialize_cdr(smp.payload.to_bytes(), "nav_msgs/msg/Odometry")
        a = smp.attachment.to_bytes() if smp.attachment is not None else None
        got.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, float(m.twist.twist.linear.x),
                    float(m.twist.twist.angular.z), m.header.frame_id, m.child_frame_id, a))
    sub = sess.declare_subscriber(key, cb)
    try:
        wait_until(lambda: len(got) >= 10, 10.0)
        idle = list(got)
        check(len(idle) >= 10, f"{wire}: odometry while idle ({len(idle)} samples within 10 s)")
        gaps = [(b[0] - a[0]) / 1e9 for a, b in zip(idle, idle[1:])]
        check(gaps and all(abs(g - scale / rate) < 1e-3 for g in gaps),
              f"{wire}: samples {scale / rate} wall s apart by their stamps")
        check(all(x[1] == 0.0 and x[2] == 0.0 for x in idle), f"{wire}: zero twist while idle")
        check(all(x[3] == "odom" and x[4] == "base_link" for x in idle), f"{wire}: frames odom -> base_link")
        if wire == "rmw-zenoh":
            check(all(x[5] is not None and unatt(x[5])[1] == x[0] for x in idle),
                  f"{wire}: attachment source timestamp = header stamp")
        else:
            check(all(x[5] is None for x in idle), f"{wire}: no attachment")
        nav = f.cmd({"cmd": "navigate", "goal": 3})
        r = f.wait("route")
        first = r["edges"][0]
        h = f.cmd({"cmd": "hold", "s": 3.0, "edge": first, "after_m": 0.5})
        check(h.get("armed") is True, f"{wire}: hold armed on edge {first}")
        f.wait("goal_done", timeout=30, pred=lambda e: e["goal_id"] == nav["goal_id"])
        done = f.wait("edge_done", timeout=10, pred=lambda e: e["edge"] == first)
        check(abs(done["held_s"] - 3.0) < 1e-6, f"{wire}: edge_done held_s 3 ({done['held_s']})")
        # The samples published up to the edge's end have arrived once two later ones have.
        n = len(got)
        wait_until(lambda: len(got) >= n + 2, 5.0)
        moving = [x for x in got if x[1] > 0]
        check(moving and all(abs(x[1] - SPEED) < 1e-9 and x[2] == 0.0 for x in moving),
              f"{wire}: driving at {SPEED} m/s, no turn")
        # the still run between the first and the last moving sample is the hold
        i0 = got.index(moving[0])
        i1 = got.index(moving[-1])
        still = [x for x in got[i0:i1] if x[1] == 0.0]
        check(abs(len(still) - 3.0 * rate) <= 1, f"{wire}: {len(still)} still samples mid-route for a 3 s hold")
    finally:
        sub.undeclare()
        sess.close()
        f.quit()


def test_exit_paths():
    print("== exit paths", flush=True)
    f = FakeProc()
    f.p.stdin.close()
    check(f.p.wait(timeout=10) == 0, "EOF on stdin -> exit 0")
    f = FakeProc()
    f.p.send_signal(signal.SIGTERM)
    check(f.p.wait(timeout=10) == 0, "SIGTERM -> exit 0")


def test_real_graph():
    print("== real graph (aws_graph.geojson)", flush=True)
    if not os.path.exists(AWS):
        print("  skip (no shared data)")
        return
    f = FakeProc("--start-node", "0", "--distance-weight", "1.0", graph=AWS)
    try:
        f.cmd({"cmd": "navigate", "goal": 3})
        r = f.wait("route")
        check(r["nodes"][0] == 0 and r["nodes"][-1] == 3 and len(r["edges"]) >= 2, f"aws: route 0 -> 3 {r['edges']}")
        d = f.wait("goal_done", timeout=20)
        check(d["status"] == "succeeded", "aws: succeeded")
    finally:
        f.quit()


def main():
    t0 = time.time()
    for test, args in [(test_wire, ("rmw-zenoh",)), (test_wire, ("ros2dds",)), (test_wrong_hash, ()),
                       (test_action_services, ()), (test_odometry, ("rmw-zenoh",)),
                       (test_odometry, ("ros2dds",)), (test_exit_paths, ()), (test_real_graph, ())]:
        # one test's exception does not hide the others
        try:
            test(*args)
        except Exception:
            traceback.print_exc()
            FAILS.append(f"exception in {test.__name__}{args}")
    print(f"{len(PASSES)} passed, {len(FAILS)} failed  ({time.time() - t0:.1f}s)")
    if FAILS:
        for x in FAILS:
            print("FAILED:", x)
    return 1 if FAILS else 0


if __name__ == "__main__":
    sys.exit(main())
