#!/usr/bin/env python3
"""Print the RIHS01 type hashes that the REAL ROS 2 Kilted type support reports.

Run with the venv made by setup.sh (it holds rclpy, the message packages and
the nav2_msgs subset built by the real rosidl generators):

    $KNOWMESH_ROS2_VENV/bin/python tests/ros2/type_hashes.py [--graph] [--no-rosbags]

Three independent readings per type, printed as one JSON object:

- "typesupport": what the compiled C type support says. The generated Python
  class holds a capsule with the `rosidl_message_type_support_t *` (or
  service / action type support) that rclpy hands to rcl; we call its
  `get_type_hash_func` through ctypes. This is the very value rcl passes to
  the rmw (Fast DDS puts it in USER_DATA, rmw_zenoh in its keys and tokens).
- "json": `share/<pkg>/<kind>/<Name>.json`, the type description file written
  by rosidl_generator_type_description at build time.
- "graph" (with --graph, messages only): the hash the rmw graph reports for a
  real publisher of that type after discovery (rclpy
  `get_publishers_info_by_topic(...).topic_type_hash`).
- "rosbags": the pure-Python reimplementation on PyPI, fed with the generated
  .idl files (for comparison; not authoritative).

Then "nav2_md": the table of /work/shared/spec/nav2.md, and "agree" per type.
"""
import ctypes
import importlib
import json
import os
import sys

# The table of shared/spec/nav2.md ("Type hashes"), to compare against.
NAV2_MD = {
    "std_msgs/msg/String": "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "example_interfaces/srv/AddTwoInts": "e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a",
    "nav2_msgs/srv/DynamicEdges": "857b6e430a2aa89345e2b8bddc0a4956c425d526218ae43e636577de465da316",
    "nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage": "b3fb06cc9ea9a2855e2a74b02752235e6a609a5539a74dea28ae0cc5abd8e0af",
    "action_msgs/msg/GoalStatusArray": "6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e",
}

# type name -> (python module, attribute path, kind)
TYPES = [
    ("nav2_msgs/srv/DynamicEdges", "nav2_msgs.srv", "DynamicEdges", "srv"),
    ("nav2_msgs/srv/DynamicEdges_Request", "nav2_msgs.srv", "DynamicEdges.Request", "msg"),
    ("nav2_msgs/srv/DynamicEdges_Response", "nav2_msgs.srv", "DynamicEdges.Response", "msg"),
    ("nav2_msgs/srv/DynamicEdges_Event", "nav2_msgs.srv", "DynamicEdges.Event", "msg"),
    ("nav2_msgs/msg/EdgeCost", "nav2_msgs.msg", "EdgeCost", "msg"),
    ("nav2_msgs/msg/Route", "nav2_msgs.msg", "Route", "msg"),
    ("nav2_msgs/msg/RouteNode", "nav2_msgs.msg", "RouteNode", "msg"),
    ("nav2_msgs/msg/RouteEdge", "nav2_msgs.msg", "RouteEdge", "msg"),
    ("nav2_msgs/action/ComputeAndTrackRoute", "nav2_msgs.action", "ComputeAndTrackRoute", "action"),
    ("nav2_msgs/action/ComputeAndTrackRoute_Goal", "nav2_msgs.action", "ComputeAndTrackRoute.Goal", "msg"),
    ("nav2_msgs/action/ComputeAndTrackRoute_Result", "nav2_msgs.action", "ComputeAndTrackRoute.Result", "msg"),
    ("nav2_msgs/action/ComputeAndTrackRoute_Feedback", "nav2_msgs.action", "ComputeAndTrackRoute.Feedback", "msg"),
    ("nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage", "nav2_msgs.action",
     "ComputeAndTrackRoute.Impl.FeedbackMessage", "msg"),
    ("nav2_msgs/action/ComputeAndTrackRoute_SendGoal", "nav2_msgs.action",
     "ComputeAndTrackRoute.Impl.SendGoalService", "srv"),
    ("nav2_msgs/action/ComputeAndTrackRoute_GetResult", "nav2_msgs.action",
     "ComputeAndTrackRoute.Impl.GetResultService", "srv"),
    ("action_msgs/msg/GoalStatusArray", "action_msgs.msg", "GoalStatusArray", "msg"),
    ("action_msgs/msg/GoalStatus", "action_msgs.msg", "GoalStatus", "msg"),
    ("action_msgs/msg/GoalInfo", "action_msgs.msg", "GoalInfo", "msg"),
    ("action_msgs/srv/CancelGoal", "action_msgs.srv", "CancelGoal", "srv"),
    ("unique_identifier_msgs/msg/UUID", "unique_identifier_msgs.msg", "UUID", "msg"),
    ("std_msgs/msg/String", "std_msgs.msg", "String", "msg"),
    ("std_msgs/msg/Header", "std_msgs.msg", "Header", "msg"),
    ("geometry_msgs/msg/Point", "geometry_msgs.msg", "Point", "msg"),
    ("geometry_msgs/msg/PoseStamped", "geometry_msgs.msg", "PoseStamped", "msg"),
    ("nav_msgs/msg/Path", "nav_msgs.msg", "Path", "msg"),
    ("builtin_interfaces/msg/Time", "builtin_interfaces.msg", "Time", "msg"),
    ("builtin_interfaces/msg/Duration", "builtin_interfaces.msg", "Duration", "msg"),
]


class TypeHash(ctypes.Structure):  # rosidl_runtime_c/type_hash.h
    _fields_ = [("version", ctypes.c_uint8), ("value", ctypes.c_uint8 * 32)]


HASH_FN = ctypes.CFUNCTYPE(ctypes.POINTER(TypeHash), ctypes.c_void_p)


class MsgTS(ctypes.Structure):  # rosidl_runtime_c/message_type_support_struct.h
    _fields_ = [("typesupport_identifier", ctypes.c_char_p), ("data", ctypes.c_void_p),
                ("func", ctypes.c_void_p), ("get_type_hash_func", HASH_FN),
                ("get_type_description_func", ctypes.c_void_p),
                ("get_type_description_sources_func", ctypes.c_void_p)]


class SrvTS(ctypes.Structure):  # rosidl_runtime_c/service_type_support_struct.h
    _fields_ = [("typesupport_identifier", ctypes.c_char_p), ("data", ctypes.c_void_p),
                ("func", ctypes.c_void_p), ("request_typesupport", ctypes.POINTER(MsgTS)),
                ("response_typesupport", ctypes.POINTER(MsgTS)),
                ("event_typesupport", ctypes.POINTER(MsgTS)),
                ("event_message_create_handle_function", ctypes.c_void_p),
                ("event_message_destroy_handle_function", ctypes.c_void_p),
                ("get_type_hash_func", HASH_FN),
                ("get_type_description_func", ctypes.c_void_p),
                ("get_type_description_sources_func", ctypes.c_void_p)]


class ActionTS(ctypes.Structure):  # rosidl_runtime_c/action_type_support_struct.h
    _fields_ = [("goal_service_type_support", ctypes.POINTER(SrvTS)),
                ("result_service_type_support", ctypes.POINTER(SrvTS)),
                ("cancel_service_type_support", ctypes.POINTER(SrvTS)),
                ("feedback_message_type_support", ctypes.POINTER(MsgTS)),
                ("status_message_type_support", ctypes.POINTER(MsgTS)),
                ("get_type_hash_func", HASH_FN),
                ("get_type_description_func", ctypes.c_void_p),
                ("get_type_description_sources_func", ctypes.c_void_p)]


_get_ptr = ctypes.pythonapi.PyCapsule_GetPointer
_get_ptr.restype = ctypes.c_void_p
_get_ptr.argtypes = [ctypes.py_object, ctypes.c_char_p]


def resolve(module, attr):
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def hash_str(h):
    if not h:
        return None
    return "RIHS%02d_%s" % (h.contents.version, bytes(h.contents.value).hex())


def from_typesupport(cls, kind):
    if getattr(cls, "_TYPE_SUPPORT", None) is None:
        # messages: the metaclass imports it; services and actions: the class itself
        (type(cls) if kind == "msg" else cls).__import_type_support__()
    ptr = _get_ptr(cls._TYPE_SUPPORT, None)
    struct = {"msg": MsgTS, "srv": SrvTS, "action": ActionTS}[kind]
    ts = ctypes.cast(ptr, ctypes.POINTER(struct))
    return hash_str(ts.contents.get_type_hash_func(ptr))


def from_json(type_name):
    pkg, kind, name = type_name.split("/")
    base = name
    for suffix in ("_Request", "_Response", "_Event", "_Goal", "_Result", "_FeedbackMessage",
                   "_Feedback", "_SendGoal", "_GetResult"):
        if name.endswith(suffix):
            base = name[: -len(suffix)]
            break
    prefix = os.environ.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep)
    for p in prefix + [sys.prefix]:
        path = os.path.join(p, "share", pkg, kind, base + ".json")
        if os.path.exists(path):
            with open(path) as f:
                for th in json.load(f)["type_hashes"]:
                    if th["type_name"] == type_name:
                        return th["hash_string"]
            return None
    return None


def from_rosbags():
    """Hashes by rosbags (independent pure-Python code), from the .msg/.srv/.action files.

    Services and actions are split into their message parts the way rosidl
    does (Request/Response; Goal/Result/Feedback, FeedbackMessage = goal_id +
    feedback); rosbags cannot hash a service or action as a whole, nor the
    service _Event type.
    """
    try:
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    except ImportError:
        return {}
    try:
        store = get_typestore(Stores.ROS2_KILTED)
        share = os.path.join(sys.prefix, "share", "nav2_msgs")
        parts = {}
        for name in ("EdgeCost", "RouteNode", "RouteEdge", "Route"):
            with open(os.path.join(share, "msg", name + ".msg")) as f:
                parts["nav2_msgs/msg/" + name] = f.read()
        with open(os.path.join(share, "srv", "DynamicEdges.srv")) as f:
            req, resp = f.read().split("\n---\n")
        parts["nav2_msgs/srv/DynamicEdges_Request"] = req
        parts["nav2_msgs/srv/DynamicEdges_Response"] = resp
        with open(os.path.join(share, "action", "ComputeAndTrackRoute.action")) as f:
            goal, res, fb = f.read().split("\n---\n")
        a = "nav2_msgs/action/ComputeAndTrackRoute"
        parts[a + "_Goal"], parts[a + "_Result"], parts[a + "_Feedback"] = goal, res, fb
        parts[a + "_FeedbackMessage"] = (
            "unique_identifier_msgs/UUID goal_id\n" + a + "_Feedback feedback\n")
        typs = {}
        for name, text in parts.items():
            # nav2_msgs-relative names (Route, RouteNode...) must be qualified for rosbags
            text = "\n".join(
                ("nav2_msgs/" + line.strip()) if line.strip().split(" ")[0].rstrip("[]") in
                ("Route", "RouteNode", "RouteEdge", "EdgeCost") else line
                for line in text.splitlines())
            for key, val in get_types_from_msg(text, name).items():
                # rosbags files "pkg/srv/X" under "pkg/srv/msg/X"; use the real name
                typs[key.replace("/srv/msg/", "/srv/")] = val
        store.register(typs)
    except Exception as e:
        sys.stderr.write("rosbags comparison failed: %r\n" % (e,))
        return {}
    out = {}
    for type_name, *_ in TYPES:
        try:
            out[type_name] = store.hash_rihs01(type_name)
        except Exception:
            out[type_name] = None
    return out


def from_graph(names):
    """Create a publisher per message type and read the hash the rmw graph reports."""
    import random
    import time
    os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"   # never leave the machine
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(120, 200)))
    import rclpy
    from rclpy.qos import QoSProfile
    rclpy.init()
    node = rclpy.create_node("knowmesh_type_hashes")
    topics = {}
    for i, (type_name, module, attr, kind) in enumerate(names):
        if kind != "msg" or "/action/" in type_name and not type_name.endswith("FeedbackMessage"):
            continue
        topic = "/knowmesh_type_hashes/t%d" % i
        node.create_publisher(resolve(module, attr), topic, QoSProfile(depth=1))
        topics[type_name] = topic
    out = {}
    deadline = time.time() + 5
    while time.time() < deadline and len(out) < len(topics):
        rclpy.spin_once(node, timeout_sec=0.1)
        for type_name, topic in topics.items():
            for info in node.get_publishers_info_by_topic(topic):
                h = info.topic_type_hash
                out[type_name] = str(h) if h is not None else None
    node.destroy_node()
    rclpy.shutdown()
    return out


def main():
    want_graph = "--graph" in sys.argv
    rb = {} if "--no-rosbags" in sys.argv else from_rosbags()
    graph = from_graph(TYPES) if want_graph else {}
    result = {}
    for type_name, module, attr, kind in TYPES:
        entry = {}
        try:
            entry["typesupport"] = from_typesupport(resolve(module, attr), kind)
        except Exception as e:
            entry["typesupport"] = None
            entry["typesupport_error"] = repr(e)
        entry["json"] = from_json(type_name)
        if type_name in graph:
            entry["graph"] = graph[type_name]
        if rb.get(type_name):
            entry["rosbags"] = rb[type_name]
        if type_name in NAV2_MD:
            entry["nav2_md"] = "RIHS01_" + NAV2_MD[type_name]
        values = {v for k, v in entry.items() if k in ("typesupport", "json", "graph", "rosbags", "nav2_md")}
        entry["agree"] = len(values) == 1 and None not in values
        if entry.get("typesupport", "").endswith("0" * 64) if entry.get("typesupport") else False:
            entry["warning"] = "all-zero hash (incomplete dependencies at generation time?)"
        result[type_name] = entry
    for type_name in NAV2_MD:
        if type_name not in result:
            result[type_name] = {"nav2_md": "RIHS01_" + NAV2_MD[type_name],
                                 "note": "package not installed here"}
    json.dump(result, sys.stdout, indent=2, sort_keys=True)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
