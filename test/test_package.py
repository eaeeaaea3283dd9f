"""Package layout: the core imports no ROS, and every executable is runnable by `ros2 run`."""

import ast
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _executables() -> dict[str, str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "EXECUTABLES":
            return ast.literal_eval(node.value)
    raise AssertionError("no EXECUTABLES in setup.py")


def test_importing_the_core_does_not_import_rclpy():
    code = ("import sys, orca_estimator, orca_estimator.filters.thesis_ekf, "
            "orca_estimator.sim.simulator, "
            "orca_estimator.filters.appendix_a, orca_estimator.eval.evaluation; "
            "print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


def test_the_recorder_loads_no_numerics():
    """What every node shares (nodes.runner) stays light: a recorder that pulled in numba and
    its compiler would start slower and hold a hundred MB for nothing."""
    code = ("import sys, orca_estimator.nodes.runner, orca_estimator.nodes.recorder; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


def test_every_executable_has_a_ros2_run_wrapper():
    for name, entry in _executables().items():
        wrapper = ROOT / "scripts" / name
        assert wrapper.is_file() and os.access(wrapper, os.X_OK), name
        module = entry.split(":")[0]
        assert f"from {module} import {entry.split(':')[1]}" in wrapper.read_text(), name


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "orca_estimator"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "nav_msgs", "sensor_msgs", "diagnostic_msgs", "python3-numpy"} <= deps


def test_installed_layout_in_this_venv():
    prefix = Path(sys.prefix)
    if prefix == Path(sys.base_prefix):
        pytest.skip("not run from a venv: `make test` installs the package into .venv")
    share = prefix / "share"
    assert (share / "ament_index/resource_index/packages/orca_estimator").is_file()
    assert (share / "orca_estimator/package.xml").is_file()
    assert (share / "orca_estimator/config/dnano.yaml").is_file()
    for name in _executables():
        assert (prefix / "lib/orca_estimator" / name).is_file(), name
        assert (prefix / "bin" / name).is_file(), name
