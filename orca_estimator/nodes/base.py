"""The base class of every node of the package: rclpy's Node, with a parameter whose default is
a float taking a whole number from a params file or the command line (`mass_kg: 1`,
`-p actuation_delay_s:=0`). rclpy types a parameter by its default and refuses the integer
that YAML and rcl read `1` as, so the node would not start; the offline tools' loader
(core/params) takes it as the number it is."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter


def _floats(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and bool(value) and all(
        isinstance(v, float) for v in value)


class OrcaNode(Node):
    def declare_parameter(self, name: str, value: Any = None,
                          descriptor: ParameterDescriptor | None = None,
                          ignore_override: bool = False) -> Parameter:
        override = self._parameter_overrides.get(name)  # rclpy's: the file's and -p values
        if override is not None and not ignore_override:
            if isinstance(value, float) and override.type_ == Parameter.Type.INTEGER:
                self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                            float(override.value))
            elif _floats(value) and override.type_ == Parameter.Type.INTEGER_ARRAY:
                self._parameter_overrides[name] = Parameter(
                    name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in override.value])
        return super().declare_parameter(name, value, descriptor, ignore_override)
