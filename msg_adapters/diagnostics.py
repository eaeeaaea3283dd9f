"""A car's counters and health -> diagnostic_msgs/DiagnosticStatus."""

from __future__ import annotations

import dataclasses
import math

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def status(name: str, hardware_id: str, level: str, message: str, counters,
           values: dict) -> DiagnosticStatus:
    msg = DiagnosticStatus()
    msg.name = name
    msg.hardware_id = hardware_id
    msg.level = LEVELS[level]
    msg.message = message
    items = {**dataclasses.asdict(counters), **values}
    msg.values = [KeyValue(key=k, value=_fmt(v)) for k, v in items.items()]
    return msg


def values_of(msg: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.values}
