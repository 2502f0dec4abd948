#!/usr/bin/env python3
"""CDR bytes and RIHS01 type hashes from rosbags, for knowmesh's tests.

stdin: a JSON object {"messages": [{"type": "pkg/msg/Name", "msg": {...}}, ...]}
whose message dicts use ROS field names (nested dicts, lists); stdout: a JSON
object {"cdr": ["<hex>", ...], "hashes": {"<rosidl type name>": "RIHS01_..."}}.
The encoding and the hashes are rosbags' (through fake_route_server.Types,
which registers Nav2's types with rosbags), never knowmesh's.
"""
import json
import os
import sys

import numpy as np
from rosbags.typesys.store import Nodetype

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fake_route_server import Types  # noqa: E402

NUMPY = {"uint8": np.uint8, "int8": np.int8, "uint16": np.uint16, "int16": np.int16,
         "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64, "int64": np.int64,
         "float32": np.float32, "float64": np.float64}


def build(types, name, value):
    """A rosbags message object of type `name` from a dict of ROS fields."""
    _, fields = types.ser.fielddefs[name]
    kwargs = {}
    for fname, desc in fields:
        kwargs[fname] = convert(types, desc, value[fname])
    return types.T(name)(**kwargs)


def convert(types, desc, v):
    kind, detail = desc
    if kind == Nodetype.BASE:
        base = detail[0]
        if base in NUMPY:
            return NUMPY[base](v).item() if base not in ("float32",) else float(np.float32(v))
        return v
    if kind == Nodetype.NAME:
        return build(types, detail, v)
    sub, _ = detail
    if sub[0] == Nodetype.BASE and sub[1][0] in NUMPY:
        return np.array(v, dtype=NUMPY[sub[1][0]])
    return [convert(types, sub, x) for x in v]


def main():
    req = json.load(sys.stdin)
    types = Types()
    out = [types.cdr(build(types, m["type"], m["msg"]), m["type"]).hex() for m in req["messages"]]
    json.dump({"cdr": out, "hashes": types.hashes}, sys.stdout)


if __name__ == "__main__":
    main()
