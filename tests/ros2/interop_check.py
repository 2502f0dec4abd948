#!/usr/bin/env python3
"""End-to-end smoke check: real rclpy route server <-> DDS bridge <-> zenoh client.

    $KNOWMESH_ROS2_VENV/bin/python tests/ros2/interop_check.py \
        [--bridge PATH] [--graph G.geojson] [--json-out FILE] [--keep-logs DIR]

Starts, on a random ROS domain and a random loopback port:
  1. knowmesh-ros2dds-bridge (zenoh-plugin-ros2dds 1.10.2, CycloneDDS), as a
     zenoh router listening on tcp/127.0.0.1:<port>, DDS on localhost only;
  2. route_server_node.py (rclpy, Fast DDS) on the same domain;
  3. a zenoh session (eclipse-zenoh 1.10.2, client mode) connected to the bridge.
Then, from zenoh: lists the liveliness tokens, calls adjust_edges (a zenoh get
with a CDR request, as a --wire ros2dds client would), checks the node stored
it, subscribes to the action's feedback and status while the node navigates,
decodes them with rosbags, checks the feedback order against Nav2's tracker,
and reports the wire facts (keys, encodings, attachments, payload framing).
Prints a JSON report; exits 0 when every check passed.
"""
import argparse
import json
import os
import queue
import random
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import ros2cdr  # noqa: E402

FB = "nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage"
STATUS = "action_msgs/msg/GoalStatusArray"
STATUS_NAMES = {0: "UNKNOWN", 1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED",
                5: "CANCELED", 6: "ABORTED"}


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


class Proc:
    """A child process with its stdout lines in a queue and stderr in a file."""

    def __init__(self, name, argv, env, logdir, stdin=False):
        self.name = name
        self.logdir = logdir
        self.err = open(os.path.join(logdir, name + ".stderr.log"), "w")
        self.p = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=self.err,
                                  stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                  text=True, bufsize=1)
        self.lines = queue.Queue()
        self.all = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            self.all.append(line.rstrip("\n"))
            self.lines.put(line.rstrip("\n"))

    def send(self, obj):
        self.p.stdin.write(json.dumps(obj) + "\n")
        self.p.stdin.flush()

    def wait_event(self, pred, timeout):
        deadline = time.monotonic() + timeout
        seen = []
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            seen.append(ev)
            if pred(ev):
                return ev, seen
        return None, seen

    def stop(self):
        with open(os.path.join(self.logdir, self.name + ".stdout.log"), "w") as f:
            f.write("\n".join(self.all) + "\n")
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.p.kill()
        self.err.close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bridge", default=os.environ.get("KNOWMESH_ROS2_BRIDGE") or
                    "/root/.cache/knowmesh-ci/target-bridge/release/knowmesh-ros2dds-bridge")
    ap.add_argument("--graph", default=os.path.join(HERE, "..", "..", "..", "shared", "data",
                                                    "nav2", "aws_graph.geojson"))
    ap.add_argument("--start-node", type=int, default=0)
    ap.add_argument("--goal-node", type=int, default=3)
    ap.add_argument("--time-scale", type=float, default=0.05)
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--keep-logs", default=None)
    ap.add_argument("--namespace", default="/", help="the robot's ROS namespace")
    ap.add_argument("--bridge-namespace", default="/", help="the bridge's --namespace")
    ap.add_argument("--operations", default="",
                    help="route operations of the node ('' = feedback on events only)")
    args = ap.parse_args()
    if not os.path.exists(args.graph):
        alt = "/work/shared/data/nav2/aws_graph.geojson"
        args.graph = alt if os.path.exists(alt) else args.graph

    domain = random.randint(120, 200)
    port = free_port()
    logdir = args.keep_logs or os.path.join("/tmp", "knowmesh-ros2-interop-%d" % os.getpid())
    os.makedirs(logdir, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               RMW_IMPLEMENTATION="rmw_fastrtps_cpp", ROS_DISTRO="kilted",
               RUST_LOG=os.environ.get("RUST_LOG", "zenoh_plugin_ros2dds=debug,z=info"))
    # checks: must hold. known_limitations: what the bridge + Fast DDS do today (see
    # BRIDGE.md); recorded, not failed on; each is expected False: a True means the
    # limitation went away (report it).
    report = {"domain": domain, "zenoh_endpoint": "tcp/127.0.0.1:%d" % port, "checks": {},
              "known_limitations": {}, "facts": {}}
    checks = report["checks"]
    limits = report["known_limitations"]
    procs = []
    t0 = time.monotonic()
    try:
        bridge = Proc("bridge", [args.bridge, "--listen", "tcp/127.0.0.1:%d" % port,
                                 "--domain", str(domain), "--localhost-only",
                                 "--namespace", args.bridge_namespace], env, logdir)
        procs.append(bridge)
        node = Proc("route_server_node", [
            sys.executable, os.path.join(HERE, "route_server_node.py"), "--graph", args.graph,
            "--domain", str(domain), "--start-node", str(args.start_node),
            "--time-scale", str(args.time_scale), "--distance-weight", "1.0",
            "--connect", "tcp/127.0.0.1:%d" % port, "--zenoh-mode", "client", "--bridge", "none",
            "--wait-bridge", "20", "--operations", args.operations,
            "--namespace", args.namespace, "--bridge-namespace", args.bridge_namespace],
            env, logdir, stdin=True)
        procs.append(node)
        ready, _ = node.wait_event(lambda e: e.get("event") == "ready", 60)
        checks["node_ready"] = ready is not None
        report["ready_s"] = round(time.monotonic() - t0, 2)
        if not ready:
            raise RuntimeError("node not ready")

        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps(["tcp/127.0.0.1:%d" % port]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        z = zenoh.open(conf)
        store = ros2cdr.typestore()
        T = store.types

        # ---- tokens
        tokens = sorted(str(r.ok.key_expr) for r in z.liveliness().get("@/*/@ros2_lv/**", timeout=2.0)
                        if r.ok is not None)
        report["facts"]["liveliness_tokens"] = tokens
        # zenoh key = [bridge namespace/] + full ROS name without its leading '/'
        prefix = "/".join(p.strip("/") for p in (args.bridge_namespace, args.namespace)
                          if p.strip("/"))
        prefix = prefix + "/" if prefix else ""
        report["facts"]["key_prefix"] = prefix
        svc_key = prefix + "route_server/KnowmeshTime/adjust_edges"
        checks["ss_token_for_adjust_edges"] = any(
            "/@ros2_lv/SS/" + svc_key.replace("/", "§") + "/" in t for t in tokens)
        checks["as_token_for_action"] = any(
            "/@ros2_lv/AS/" + (prefix + "compute_and_track_route").replace("/", "§") + "/" in t
            for t in tokens)

        # ---- admin space of the bridge (what it routes)
        admin = {}
        for r in z.get("@/*/ros2/**", timeout=2.0):
            if r.ok is not None:
                try:
                    admin[str(r.ok.key_expr)] = json.loads(r.ok.payload.to_bytes())
                except ValueError:
                    admin[str(r.ok.key_expr)] = r.ok.payload.to_bytes().decode("utf-8", "replace")
        report["facts"]["bridge_admin_space"] = admin

        # ---- adjust_edges through the bridge
        EC = T["nav2_msgs/msg/EdgeCost"]
        req = T["nav2_msgs/srv/DynamicEdges_Request"](
            closed_edges=np.array([11], dtype=np.uint16),
            opened_edges=np.array([], dtype=np.uint16),
            adjust_edges=[EC(edgeid=75, cost=3.5), EC(edgeid=76, cost=1.25)])
        payload = bytes(store.serialize_cdr(req, "nav2_msgs/srv/DynamicEdges_Request"))
        replies = []
        t_req = time.monotonic()
        for r in z.get(svc_key, payload=payload, timeout=7.0):
            if r.ok is not None:
                s = r.ok
                replies.append({"key": str(s.key_expr), "payload_hex": s.payload.to_bytes().hex(),
                                "encoding": str(s.encoding),
                                "attachment_hex": s.attachment.to_bytes().hex()
                                if s.attachment is not None else None})
            else:
                replies.append({"error": r.err.payload.to_bytes().decode("utf-8", "replace")})
        report["facts"]["adjust_edges_request_hex"] = payload.hex()
        report["facts"]["adjust_edges_replies"] = replies
        report["adjust_edges_rtt_s"] = round(time.monotonic() - t_req, 3)
        ok_reply = [r for r in replies if "payload_hex" in r]
        if ok_reply:
            resp = store.deserialize_cdr(bytes.fromhex(ok_reply[0]["payload_hex"]),
                                         "nav2_msgs/srv/DynamicEdges_Response")
            limits["plain_adjust_edges_got_reply"] = bool(resp.success)
        else:
            limits["plain_adjust_edges_got_reply"] = False
        ev, _ = node.wait_event(lambda e: e.get("event") == "adjust_edges", 3)
        report["facts"]["adjust_edges_event"] = ev
        limits["plain_adjust_edges_reached_node"] = ev is not None

        # Variant B: the bridge writes to DDS the CDR header, then a 16-byte request
        # header (rmw_cyclonedds framing; taken from the query's attachment when it
        # holds one), then the rest of the payload. A Fast DDS server reads the body
        # right after the CDR header. So put the body's first 16 bytes in the attachment
        # and send the rest as the payload: Fast DDS then sees the true request.
        body = payload[4:]
        if len(body) < 16:
            body = body + bytes(16 - len(body))
        replies_b = []
        t_req = time.monotonic()
        # the bridge's attachment format for a request header: b"rqh" + 16 bytes +
        # 1 byte little-endian flag (zenoh-plugin-ros2dds ros2_utils.rs CddsRequestHeader)
        for r in z.get(svc_key, payload=payload[:4] + body[16:],
                       attachment=b"rqh" + body[:16] + b"\x01",
                       timeout=8.0):
            if r.ok is not None:
                replies_b.append({"key": str(r.ok.key_expr),
                                  "payload_hex": r.ok.payload.to_bytes().hex()})
            else:
                replies_b.append({"error": r.err.payload.to_bytes().decode("utf-8", "replace")})
        report["facts"]["adjust_edges_header_in_attachment_replies"] = replies_b
        limits["header_in_attachment_got_reply"] = any("payload_hex" in r for r in replies_b)
        report["adjust_edges_b_wait_s"] = round(time.monotonic() - t_req, 3)
        ev_b, _ = node.wait_event(lambda e: e.get("event") == "adjust_edges", 3)
        report["facts"]["adjust_edges_header_in_attachment_event"] = ev_b
        checks["adjust_edges_header_in_attachment_reached_node"] = ev_b is not None
        # the request id the bridge used (first 16 body bytes) and why no reply came back
        report["facts"]["why_no_reply"] = (
            "Fast DDS replies with the plain CDR response (no 16-byte request header); the "
            "bridge expects rmw_cyclonedds' framing (CDR header + 16-byte request id + body), "
            "drops replies shorter than 20 bytes and matches the rest by that id")
        node.send({"cmd": "costs"})
        costs, _ = node.wait_event(lambda e: e.get("cmd") == "costs", 5)
        report["costs_after"] = costs
        checks["node_stored_costs"] = bool(costs) and costs["costs"] == {"75": 3.5, "76": 1.25} \
            and costs["closed"] == [11]

        # ---- feedback and status through the bridge while the node navigates
        samples = []
        lock = threading.Lock()

        def on_sample(kind):
            def cb(s):
                with lock:
                    samples.append((kind, time.monotonic(), str(s.key_expr), s.payload.to_bytes(),
                                    str(s.encoding),
                                    s.attachment.to_bytes() if s.attachment is not None else None))
            return cb

        fb_key = prefix + "compute_and_track_route/_action/feedback"
        st_key = prefix + "compute_and_track_route/_action/status"
        sub_fb = z.declare_subscriber(fb_key, on_sample("feedback"))
        sub_st = z.declare_subscriber(st_key, on_sample("status"))
        time.sleep(1.5)  # the bridge creates its DDS readers when a zenoh subscriber matches
        node.send({"cmd": "navigate", "goal": args.goal_node})
        ok, _ = node.wait_event(lambda e: e.get("cmd") == "navigate", 10)
        goal_id = ok.get("goal_id") if ok else None
        done, evs = node.wait_event(lambda e: e.get("event") == "goal_done", 120)
        time.sleep(2.5)  # trailing edge_done and status
        more = []
        while True:
            try:
                more.append(json.loads(node.lines.get_nowait()))
            except (queue.Empty, ValueError):
                break
        evs += more
        checks["goal_succeeded"] = bool(done) and done.get("status") == "succeeded"
        report["node_events"] = [e for e in evs if e.get("event") in ("route", "edge_done",
                                                                       "goal_done")]
        route = next((e for e in evs if e.get("event") == "route"), None)
        with lock:
            got = list(samples)
        fbs, sts = [], []
        for kind, t, key, pl, enc, att in got:
            if kind == "feedback":
                m = store.deserialize_cdr(pl, FB)
                fbs.append({"t": round(t - t0, 3), "goal_id": bytes(m.goal_id.uuid).hex(),
                            "rerouted": bool(m.feedback.rerouted),
                            "next": int(m.feedback.next_node_id),
                            "last": int(m.feedback.last_node_id),
                            "edge": int(m.feedback.current_edge_id),
                            "route_edges": [int(e.edgeid) for e in m.feedback.route.edges],
                            "path_poses": len(m.feedback.path.poses),
                            "ops": list(m.feedback.operations_triggered), "bytes": len(pl)})
            else:
                m = store.deserialize_cdr(pl, STATUS)
                sts.append({"t": round(t - t0, 3), "list": [
                    {"goal_id": bytes(s.goal_info.goal_id.uuid).hex(),
                     "status": STATUS_NAMES.get(int(s.status), s.status)} for s in m.status_list],
                    "bytes": len(pl)})
        report["feedback"] = fbs
        report["status"] = sts
        first_fb = next((g for g in got if g[0] == "feedback"), None)
        first_st = next((g for g in got if g[0] == "status"), None)
        for name, g in (("feedback", first_fb), ("status", first_st)):
            if g is not None:
                report["facts"][name + "_sample"] = {
                    "key": g[2], "encoding": g[4], "payload_head_hex": g[3][:24].hex(),
                    "payload_len": len(g[3]),
                    "attachment_hex": g[5].hex() if g[5] is not None else None}
        # the tracker order for this route
        if route:
            nodes, edges = route["nodes"], route["edges"]
            want = [(True, nodes[0], 0, 0)]
            for i, e in enumerate(edges):
                want.append((False, nodes[i + 1], nodes[i], e))
            want.append((False, 0, nodes[-1], 0))
            seen = []
            for f in fbs:
                k = (f["rerouted"], f["next"], f["last"], f["edge"])
                if not seen or seen[-1] != k:
                    seen.append(k)
            report["feedback_expected"] = want
            report["feedback_distinct_in_order"] = seen
            checks["feedback_order_matches_tracker"] = seen == want
            checks["feedback_goal_id_matches"] = bool(fbs) and all(
                f["goal_id"] == goal_id for f in fbs)
        statuses = [s["list"][-1]["status"] for s in sts if s["list"]]
        report["status_sequence"] = statuses
        checks["status_reached_succeeded"] = "SUCCEEDED" in statuses

        # ---- a second goal back to the start: reroute mid-edge, then cancel
        with lock:
            samples.clear()
        node.send({"cmd": "navigate", "goal": args.start_node})
        ok2, _ = node.wait_event(lambda e: e.get("cmd") == "navigate", 10)
        goal2 = ok2.get("goal_id") if ok2 else None
        time.sleep(0.3 * args.time_scale / 0.05 + 0.3)
        node.send({"cmd": "reroute"})
        rr, evs2 = node.wait_event(lambda e: e.get("event") == "route" and e.get("rerouted"), 10)
        time.sleep(0.3)
        node.send({"cmd": "cancel"})
        gd, evs3 = node.wait_event(lambda e: e.get("event") == "goal_done", 10)
        time.sleep(1.0)
        with lock:
            got2 = list(samples)
        fb2 = []
        st2 = []
        for kind, t, key, pl, enc, att in got2:
            if kind == "feedback":
                m = store.deserialize_cdr(pl, FB).feedback
                fb2.append((bool(m.rerouted), int(m.next_node_id), int(m.last_node_id),
                            int(m.current_edge_id)))
            else:
                m = store.deserialize_cdr(pl, STATUS)
                st2 += [STATUS_NAMES.get(int(x.status)) for x in m.status_list
                        if bytes(x.goal_info.goal_id.uuid).hex() == goal2]
        distinct2 = [k for i, k in enumerate(fb2) if i == 0 or fb2[i - 1] != k]
        report["second_goal"] = {"rerouted_route": rr, "goal_done": gd,
                                 "feedback_distinct": distinct2, "status": st2}
        rerouted_fb = [k for k in distinct2[1:] if k[0]]
        checks["reroute_feedback_rerouted_true"] = bool(rerouted_fb)
        if rr and rr.get("continuing_edge") is not None and rerouted_fb:
            e = rr["continuing_edge"]
            checks["reroute_feedback_keeps_current_edge"] = rerouted_fb[0][3] == e
        checks["cancel_goal_done_canceled"] = bool(gd) and gd.get("status") == "canceled"
        checks["cancel_status_canceled"] = "CANCELED" in st2

        # ---- late joiner: the transient-local status via an advanced subscriber
        try:
            late = []
            import zenoh.ext as zext
            asub = zext.declare_advanced_subscriber(
                z, st_key, lambda s: late.append(s.payload.to_bytes()),
                history=zext.HistoryConfig(detect_late_publishers=True))
            time.sleep(2.0)
            report["facts"]["late_advanced_subscriber_status_samples"] = len(late)
            checks["status_history_for_late_advanced_subscriber"] = len(late) > 0
            asub.undeclare()
        except Exception as e:  # API differences: report, don't fail
            report["facts"]["late_advanced_subscriber_error"] = repr(e)
        plain = []
        sub3 = z.declare_subscriber(st_key, lambda s: plain.append(1))
        time.sleep(1.0)
        report["facts"]["late_plain_subscriber_status_samples"] = len(plain)
        sub3.undeclare()
        sub_fb.undeclare()
        sub_st.undeclare()

        # ---- restart: the route server node goes away and comes back
        def ss_present():
            return any("/@ros2_lv/SS/" + svc_key.replace("/", "§") + "/" in str(r.ok.key_expr)
                       for r in z.liveliness().get("@/*/@ros2_lv/**", timeout=1.0)
                       if r.ok is not None)
        node.send({"cmd": "restart", "down_s": 4})
        node.wait_event(lambda e: e.get("cmd") == "restart", 10)
        t_r = time.monotonic()
        gone_after = None
        while time.monotonic() - t_r < 4.0:
            if not ss_present():
                gone_after = round(time.monotonic() - t_r, 2)
                break
            time.sleep(0.2)
        back, _ = node.wait_event(lambda e: e.get("event") == "ready", 30)
        back_after = None
        while back and time.monotonic() - t_r < 30:
            if ss_present():
                back_after = round(time.monotonic() - t_r, 2)
                break
            time.sleep(0.2)
        report["restart"] = {"token_gone_after_s": gone_after, "token_back_after_s": back_after}
        checks["restart_token_went_away"] = gone_after is not None
        checks["restart_token_came_back"] = back_after is not None
        node.send({"cmd": "costs"})
        c2, _ = node.wait_event(lambda e: e.get("cmd") == "costs", 5)
        checks["restart_forgot_costs"] = bool(c2) and c2["costs"] == {} and c2["closed"] == []
        node.send({"cmd": "quit"})
        node.wait_event(lambda e: e.get("cmd") == "quit", 5)
        z.close()
    except Exception as e:
        report["error"] = repr(e)
    finally:
        for p in reversed(procs):
            p.stop()
        report["node_stdout_tail"] = procs[1].all[-5:] if len(procs) > 1 else []
    report["passed"] = bool(checks) and all(checks.values()) and "error" not in report
    report["wall_s"] = round(time.monotonic() - t0, 1)
    out = json.dumps(report, indent=1, default=str)
    if args.json_out:
        with open(args.json_out, "w") as f:
            f.write(out + "\n")
    print(json.dumps({"passed": report["passed"], "checks": checks,
                      "known_limitations (expected false)": limits,
                      "error": report.get("error"), "logs": logdir}, indent=1))
    if not args.keep_logs and report["passed"]:
        shutil.rmtree(logdir, ignore_errors=True)
    sys.exit(0 if report["passed"] else 1)


if __name__ == "__main__":
    main()
