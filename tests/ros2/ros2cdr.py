"""CDR for the Nav2 route types with rosbags (PyPI), independent of rclpy.

Used by interop_check.py on the zenoh side of the DDS bridge. The nav2_msgs
definitions are read from tests/ros2/nav2_msgs (the same field definitions
as Nav2's, see its package.xml), the standard ones come with rosbags' Kilted
type store.
"""
import os

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

HERE = os.path.dirname(os.path.abspath(__file__))
PKG = os.path.join(HERE, "nav2_msgs")
LOCAL = ("Route", "RouteNode", "RouteEdge", "EdgeCost")


def _qualify(text):
    out = []
    for line in text.splitlines():
        first = line.strip().split(" ")[0] if line.strip() else ""
        if first.split("[")[0] in LOCAL:
            line = "nav2_msgs/" + line.strip()
        out.append(line)
    return "\n".join(out) + "\n"


def typestore():
    store = get_typestore(Stores.ROS2_KILTED)
    parts = {}
    for name in LOCAL:
        with open(os.path.join(PKG, "msg", name + ".msg")) as f:
            parts["nav2_msgs/msg/" + name] = f.read()
    with open(os.path.join(PKG, "srv", "DynamicEdges.srv")) as f:
        req, resp = f.read().split("\n---\n")
    parts["nav2_msgs/srv/DynamicEdges_Request"] = req
    parts["nav2_msgs/srv/DynamicEdges_Response"] = resp
    with open(os.path.join(PKG, "action", "ComputeAndTrackRoute.action")) as f:
        goal, res, fb = f.read().split("\n---\n")
    a = "nav2_msgs/action/ComputeAndTrackRoute"
    parts[a + "_Goal"], parts[a + "_Result"], parts[a + "_Feedback"] = goal, res, fb
    parts[a + "_FeedbackMessage"] = "unique_identifier_msgs/UUID goal_id\n%s_Feedback feedback\n" % a
    typs = {}
    for name, text in parts.items():
        for key, val in get_types_from_msg(_qualify(text), name).items():
            typs[key.replace("/srv/msg/", "/srv/")] = val
    store.register(typs)
    return store
