"""Complete message definitions in rosbag2's `ros2msg` encoding: the type's .msg text, then
each dependency's, each after a line of 80 '=' and a line 'MSG: pkg/Type' (the name as the
fields write it, which is how rosbag2's LocalMessageDefinitionSource names it and what
Foxglove's parser matches). The .msg files come from the installed interface packages
(share/<pkg>/msg/<Type>.msg)."""

from __future__ import annotations

import functools
import os
import re
import sys
from pathlib import Path

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}
DELIMITER = "=" * 80


class MessageDefinitionError(LookupError):
    pass


def share_dirs() -> list[Path]:
    prefixes = [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    seen, out = set(), []
    for p in filter(None, prefixes):
        d = Path(p) / "share"
        if d.is_dir() and d not in seen:
            seen.add(d)
            out.append(d)
    return out


def normalise(msgtype: str) -> str:
    """'geometry_msgs/PoseStamped' or 'geometry_msgs/msg/PoseStamped' -> the latter."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return msgtype
    raise MessageDefinitionError(f"not a message type name: {msgtype!r}")


@functools.cache
def msg_text(msgtype: str) -> str:
    pkg, _, name = normalise(msgtype).split("/")
    for share in share_dirs():
        path = share / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    raise MessageDefinitionError(
        f"no definition for {msgtype}: {pkg}/msg/{name}.msg is in none of "
        f"{', '.join(str(s) for s in share_dirs()) or 'no share directory'}")


_FIELD = re.compile(r"^\s*([A-Za-z][\w/]*)")


def dependencies(msgtype: str) -> list[str]:
    pkg = normalise(msgtype).split("/")[0]
    out = []
    for line in msg_text(msgtype).splitlines():
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        m = _FIELD.match(body)
        if not m:
            continue
        base = re.sub(r"(\[.*\]|<=\d+)$", "", m.group(1))
        if base in PRIMITIVES:  # constants (uint8 OK=0) are always primitives
            continue
        dep = normalise(base if "/" in base else f"{pkg}/{base}")
        if dep not in out:
            out.append(dep)
    return out


@functools.cache
def full_definition(msgtype: str) -> str:
    """The complete ros2msg definition of msgtype, dependencies included."""
    msgtype = normalise(msgtype)
    order: list[str] = []
    stack = list(reversed(dependencies(msgtype)))
    while stack:
        dep = stack.pop()
        if dep in order or dep == msgtype:
            continue
        order.append(dep)
        stack.extend(reversed(dependencies(dep)))
    parts = [msg_text(msgtype).rstrip("\n")]
    for dep in order:
        pkg, _, name = dep.split("/")
        parts.append(f"{DELIMITER}\nMSG: {pkg}/{name}\n{msg_text(dep).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"
