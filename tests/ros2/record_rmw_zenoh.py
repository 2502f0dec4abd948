#!/usr/bin/env python3
"""Record what a real ROS 2 (rmw_zenoh) Nav2 route server puts on zenoh, as JSON lines.

For a user WITH ROS 2 + rmw_zenoh (Jazzy >= 0.2.x, Kilted, Rolling: zenoh 1.x
wire format) and a running Nav2 route server. Needs only `pip install
eclipse-zenoh` (1.x; use the version your rmw_zenoh vendors, e.g. 1.10.x) and
optionally `rosbags` (decodes the CDR payloads into the JSON too).

    python3 record_rmw_zenoh.py --connect tcp/127.0.0.1:7447 --domain 0 \
        [--namespace /] [--scorer DynamicEdgesScorer] [--duration 120] \
        [--adjust-edge 12=3.5 ...] [--out nav2_rmw_zenoh.jsonl]

Connect it to the robot's router (rmw_zenohd, default tcp/localhost:7447) in
client or peer mode, start it, then drive a `compute_and_track_route` goal
(e.g. from RViz or `ros2 action send_goal`). It records, each on one line:

- {"kind":"token","op":"put"|"delete","key":...,"parsed":{...}}: every
  liveliness token under `@ros2_lv/<domain>/**` (the initial ones via a
  liveliness get, then changes), parsed as rmw_zenoh's liveliness_utils.cpp
  writes them:
  `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS|SS|SC>/<enclave>/<ns>/<node>`
  `[/<topic>/<type>/<type hash>/<qos>]`, `/` inside a part written as `%`;
- {"kind":"sample",...}: every publication on `<domain>/**` whose key names
  one of the action's topics (feedback, status) or --key given, with its
  payload (hex), encoding, timestamp and the attachment (hex and decoded as
  rmw_zenoh's AttachmentData: int64 sequence number, int64 source timestamp
  ns, 16-byte source GID, zenoh-ext serialized: 8 + 8 + 1 + 16 = 33 bytes);
- {"kind":"history",...}: the transient-local status as a late joiner sees it
  (zenoh-ext advanced subscriber with history, as rmw_zenoh's
  transient-local subscriptions do);
- {"kind":"query"/"reply",...}: one DynamicEdges round trip: a zenoh get on
  `<domain>/<ns>/route_server/<scorer>/adjust_edges/nav2_msgs::srv::dds_::DynamicEdges_/<hash>`
  with a CDR request and a valid 33-byte attachment (empty request unless
  --adjust-edge; an empty one changes nothing in the scorer), and the
  reply(ies) with their attachments; also the same get WITHOUT attachment
  (the server is expected to drop it: no reply);
- {"kind":"meta",...}: first line: arguments, zenoh id, versions.

It is meant for a later replay test of knowmesh's `--wire rmw-zenoh`. It can
be exercised against any zenoh traffic: `--domain` and `--key` select what it
listens to, and `--self-test` runs it against a tiny emulation of those
entities inside the same process (no ROS needed).
"""
import argparse
import json
import os
import struct
import sys
import threading
import time

import zenoh

DYN_EDGES_TYPE = "nav2_msgs::srv::dds_::DynamicEdges_"
DYN_EDGES_HASH = "RIHS01_857b6e430a2aa89345e2b8bddc0a4956c425d526218ae43e636577de465da316"
FEEDBACK_TYPE = "nav2_msgs::action::dds_::ComputeAndTrackRoute_FeedbackMessage_"
STATUS_TYPE = "action_msgs::msg::dds_::GoalStatusArray_"
ENTITY_KINDS = {"NN": "node", "MP": "publisher", "MS": "subscription", "SS": "service",
                "SC": "client"}


def unmangle(s):
    return s.replace("%", "/")


def parse_token(key):
    """rmw_zenoh liveliness token -> dict (None when not one)."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != "@ros2_lv":
        return None
    out = {"domain": parts[1], "zid": parts[2], "nid": parts[3], "eid": parts[4],
           "entity": parts[5], "entity_kind": ENTITY_KINDS.get(parts[5], "?"),
           "enclave": unmangle(parts[6]), "namespace": unmangle(parts[7]),
           "node": unmangle(parts[8])}
    if len(parts) >= 13:
        out.update({"name": unmangle(parts[9]), "type": unmangle(parts[10]),
                    "type_hash": unmangle(parts[11]), "qos": "/".join(parts[12:])})
    return out


def make_attachment(seq, ts_ns, gid):
    """rmw_zenoh AttachmentData::serialize_to_zbytes (zenoh-ext serializer)."""
    assert len(gid) == 16
    return struct.pack("<qq", seq, ts_ns) + bytes([16]) + bytes(gid)


def parse_attachment(b):
    if b is None:
        return None
    if len(b) == 33 and b[16] == 16:
        seq, ts = struct.unpack_from("<qq", b, 0)
        return {"sequence_number": seq, "source_timestamp_ns": ts, "source_gid": b[17:].hex()}
    return {"undecoded": True, "len": len(b)}


def cdr_decode(store, typ, payload):
    """Decode with rosbags when available and the type known (best effort)."""
    if store is None:
        return None
    try:
        msg = store.deserialize_cdr(payload, typ)
    except Exception as e:
        return {"error": repr(e)}

    def conv(v):
        if hasattr(v, "__dataclass_fields__"):
            return {k: conv(getattr(v, k)) for k in v.__dataclass_fields__
                    if k != "__msgtype__" and not k.isupper()}     # constants are class data
        if hasattr(v, "tolist"):
            return v.tolist()
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v
    d = conv(msg)
    if isinstance(d, dict) and "feedback" in d and isinstance(d["feedback"], dict):
        path = d["feedback"].get("path")
        if isinstance(path, dict) and isinstance(path.get("poses"), list):
            path["poses"] = "%d poses" % len(path["poses"])   # keep lines short
    return d


def load_store():
    try:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        import ros2cdr  # tests/ros2/ros2cdr.py, when run from the repo
        return ros2cdr.typestore()
    except Exception:
        pass
    try:
        from rosbags.typesys import Stores, get_typestore
        return get_typestore(Stores.ROS2_KILTED)   # without nav2_msgs: status only
    except Exception:
        return None


def ros_type_of_key(key):
    """`<domain>/<name>/<pkg::kind::dds_::Name_>/<hash>` -> `pkg/kind/Name`."""
    parts = key.split("/")
    for p in parts:
        if "::dds_::" in p:
            pkg, kind, _, name = p.split("::")
            return "%s/%s/%s" % (pkg, kind, name[:-1] if name.endswith("_") else name)
    # keys without a type (zenoh-bridge-ros2dds): guess the Nav2 action topics
    if key.endswith("compute_and_track_route/_action/feedback"):
        return "nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage"
    if key.endswith("/_action/status") or key == "_action/status":
        return "action_msgs/msg/GoalStatusArray"
    return None


class Recorder:
    def __init__(self, out, store):
        self.out = out
        self.store = store
        self.lock = threading.Lock()
        self.counts = {}
        self.t0 = time.time()

    def write(self, rec):
        rec.setdefault("t", round(time.time() - self.t0, 6))
        with self.lock:
            self.counts[rec["kind"]] = self.counts.get(rec["kind"], 0) + 1
            self.out.write(json.dumps(rec, separators=(",", ":"), default=str) + "\n")
            self.out.flush()

    def sample_rec(self, kind, s, extra=None):
        payload = s.payload.to_bytes()
        att = s.attachment.to_bytes() if s.attachment is not None else None
        key = str(s.key_expr)
        rec = {"kind": kind, "key": key, "sample_kind": str(s.kind),
               "encoding": str(s.encoding), "payload_hex": payload.hex(), "len": len(payload),
               "attachment_hex": att.hex() if att is not None else None,
               "attachment": parse_attachment(att),
               "timestamp": str(s.timestamp) if s.timestamp is not None else None}
        typ = ros_type_of_key(key)
        if typ and self.store is not None and typ in self.store.types:
            rec["decoded"] = cdr_decode(self.store, typ, payload)
        if extra:
            rec.update(extra)
        return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--mode", default="client", choices=["client", "peer"])
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    ap.add_argument("--namespace", default="/")
    ap.add_argument("--scorer", default="DynamicEdgesScorer")
    ap.add_argument("--action", default="compute_and_track_route")
    ap.add_argument("--key", action="append", default=[],
                    help="extra key expressions to record samples on")
    ap.add_argument("--all-samples", action="store_true",
                    help="record every sample on <domain>/** (can be a lot)")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--adjust-edge", action="append", default=[], metavar="EDGE=COST")
    ap.add_argument("--no-service", action="store_true", help="don't send the DynamicEdges get")
    ap.add_argument("--service-key", default=None, help="override the full service key")
    ap.add_argument("--out", default="nav2_rmw_zenoh.jsonl")
    ap.add_argument("--self-test", action="store_true")
    a = ap.parse_args(argv)

    ns = a.namespace.strip("/")
    prefix = "%d/%s" % (a.domain, (ns + "/") if ns else "")
    fb_key = "%s%s/_action/feedback/**" % (prefix, a.action)
    st_key = "%s%s/_action/status/**" % (prefix, a.action)
    svc_key = a.service_key or "%sroute_server/%s/adjust_edges/%s/%s" % (
        prefix, a.scorer, DYN_EDGES_TYPE, DYN_EDGES_HASH)

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(a.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if a.connect:
        conf.insert_json5("connect/endpoints", json.dumps(a.connect))
    if a.listen:
        conf.insert_json5("listen/endpoints", json.dumps(a.listen))
    z = zenoh.open(conf)
    emu = SelfTest(z, a.domain, prefix, a.action, svc_key) if a.self_test else None

    out = open(a.out, "w")
    rec = Recorder(out, load_store())
    rec.write({"kind": "meta", "args": vars(a), "zid": str(z.zid()),
               "keys": {"feedback": fb_key, "status": st_key, "service": svc_key},
               "zenoh_python": getattr(zenoh, "__version__", "?")})

    # liveliness: current tokens, then changes
    lv_key = "@ros2_lv/%d/**" % a.domain
    for r in z.liveliness().get(lv_key, timeout=3.0):
        if r.ok is not None:
            k = str(r.ok.key_expr)
            rec.write({"kind": "token", "op": "initial", "key": k, "parsed": parse_token(k)})
    lv_sub = z.liveliness().declare_subscriber(
        lv_key, lambda s: rec.write({"kind": "token", "op": str(s.kind).lower(),
                                     "key": str(s.key_expr),
                                     "parsed": parse_token(str(s.key_expr))}))

    subs = []
    keys = ["%d/**" % a.domain] if a.all_samples else [fb_key, st_key] + a.key
    for k in keys:
        subs.append(z.declare_subscriber(k, lambda s: rec.write(rec.sample_rec("sample", s))))

    # transient-local status as a late joiner (advanced subscriber with history)
    try:
        import zenoh.ext as zext
        subs.append(zext.declare_advanced_subscriber(
            z, st_key, lambda s: rec.write(rec.sample_rec("history", s)),
            history=zext.HistoryConfig(detect_late_publishers=True)))
    except Exception as e:
        rec.write({"kind": "note", "text": "no advanced subscriber: %r" % (e,)})

    # one DynamicEdges round trip, with and without a valid attachment
    if not a.no_service:
        time.sleep(1.0)
        do_service(z, rec, svc_key, a.adjust_edge)

    deadline = time.time() + a.duration
    try:
        while time.time() < deadline:
            time.sleep(0.2)
            if emu is not None and emu.done:
                break
    except KeyboardInterrupt:
        pass
    rec.write({"kind": "summary", "counts": dict(rec.counts)})
    for s in subs:
        s.undeclare()
    lv_sub.undeclare()
    if emu is not None:
        emu.close()
    z.close()
    out.close()
    sys.stderr.write("record_rmw_zenoh: wrote %s %s\n" % (a.out, json.dumps(rec.counts)))
    return rec.counts


def dyn_edges_request(pairs):
    """CDR (little endian, with the 4-byte encapsulation header) of DynamicEdges_Request."""
    body = bytearray()

    def align(n):
        while len(body) % n:
            body.append(0)
    body += struct.pack("<I", 0)          # closed_edges: empty
    body += struct.pack("<I", 0)          # opened_edges: empty
    body += struct.pack("<I", len(pairs))  # adjust_edges
    for e, c in pairs:
        align(2)
        body += struct.pack("<H", e)
        align(4)
        body += struct.pack("<f", c)
    return b"\x00\x01\x00\x00" + bytes(body)


def do_service(z, rec, key, adjust):
    pairs = []
    for item in adjust:
        e, c = item.split("=")
        pairs.append((int(e), float(c)))
    payload = dyn_edges_request(pairs)
    gid = os.urandom(16)
    for label, att in (("with_attachment", make_attachment(1, time.time_ns(), gid)),
                       ("without_attachment", None)):
        rec.write({"kind": "query", "variant": label, "key": key, "payload_hex": payload.hex(),
                   "attachment_hex": att.hex() if att is not None else None})
        t = time.time()
        n = 0
        kw = {"payload": payload, "timeout": 5.0}
        if att is not None:
            kw["attachment"] = att
        for r in z.get(key, **kw):
            n += 1
            if r.ok is not None:
                rec.write(rec.sample_rec("reply", r.ok, {"variant": label,
                                                         "rtt_s": round(time.time() - t, 4)}))
            else:
                rec.write({"kind": "reply_error", "variant": label,
                           "payload": r.err.payload.to_bytes().decode("utf-8", "replace")})
        if n == 0:
            rec.write({"kind": "no_reply", "variant": label, "waited_s": round(time.time() - t, 2)})


class SelfTest:
    """A tiny in-process emulation of an rmw_zenoh route server (for testing the recorder)."""

    def __init__(self, z, domain, prefix, action, svc_key):
        self.z, self.done = z, False
        zid = str(z.zid())
        node = "@ros2_lv/%d/%s/0/%%s/%%s/%%%%/%%%%/route_server" % (domain, zid)
        fb = "%s%s/_action/feedback/%s/RIHS01_b3fb06cc9ea9a2855e2a74b02752235e6a609a5539a74dea28ae0cc5abd8e0af" % (prefix, action, FEEDBACK_TYPE)
        self.tokens = [
            z.liveliness().declare_token(node % (0, "NN")),
            z.liveliness().declare_token(
                (node % (1, "SS")) + "/" + svc_key.split("/", 1)[1].split("/" + DYN_EDGES_TYPE)[0]
                .replace("/", "%") + "/" + DYN_EDGES_TYPE + "/" + DYN_EDGES_HASH + "/::,10:,:,:,,"),
        ]
        self.gid = os.urandom(16)
        self.seq = 0

        def on_query(q):
            att = q.attachment.to_bytes() if q.attachment is not None else None
            if parse_attachment(att) is None or "undecoded" in (parse_attachment(att) or {}):
                return                                   # dropped, as rmw_zenoh does
            req = parse_attachment(att)
            reply_att = make_attachment(req["sequence_number"], time.time_ns(),
                                        bytes.fromhex(req["source_gid"]))
            q.reply(q.key_expr, b"\x00\x01\x00\x00\x01", attachment=reply_att)
        self.qable = z.declare_queryable(svc_key, on_query)
        self.pub = z.declare_publisher(fb)
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        time.sleep(2.5)
        for i in range(3):
            self.seq += 1
            self.pub.put(b"\x00\x01\x00\x00" + bytes(16) + struct.pack("<HHH", 0, i, 0),
                         attachment=make_attachment(self.seq, time.time_ns(), self.gid))
            time.sleep(0.1)
        time.sleep(0.5)
        self.done = True

    def close(self):
        for t in self.tokens:
            t.undeclare()
        self.qable.undeclare()
        self.pub.undeclare()


if __name__ == "__main__":
    main()
