"""ament_python package: installable by colcon on the lab PC and by pip into a venv."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "orca_estimator"

# Executable name -> entry point. Each also has a wrapper in scripts/, installed to
# lib/orca_estimator, because `ros2 run` looks only there (pip puts console scripts in bin/).
EXECUTABLES = {
    "orca_demo": "orca_estimator.cli.demo:main",
    "estimator_node": "orca_estimator.nodes.estimator_node:main",
    "recorder": "orca_estimator.nodes.recorder:main",
    "orca_play": "orca_estimator.nodes.player:main",
    "bridge_node": "orca_estimator.nodes.bridge_node:main",
    "firmware_sim": "orca_estimator.sim.firmware_sim:main",
    "sim_car": "orca_estimator.nodes.sim_car:main",
    "controller": "orca_estimator.nodes.controller:main",
    "mpc_node": "orca_estimator.nodes.mpc_node:main",
    "viz_node": "orca_estimator.nodes.viz_node:main",
    "orca_rig": "orca_estimator.nodes.rig:main",
    "orca_replay": "orca_estimator.cli.replay:main",
    "orca_identify": "orca_estimator.cli.identify:main",
    "orca_sim_bag": "orca_estimator.cli.sim_bag:main",
    "orca_import_csv": "orca_estimator.cli.import_csv:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    package_data={PACKAGE: ["data/orca_mpcc/*.json", "data/orca_mpcc/*.md", "data/*.dbc"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"lib/{PACKAGE}", [f"scripts/{name}" for name in EXECUTABLES]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="orca_estimator developers",
    maintainer_email="orca-estimator@example.org",
    description="EKF state estimator for 1:43 RC race cars, with ROS 2 nodes and MCAP tools",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={"console_scripts": [f"{k} = {v}" for k, v in EXECUTABLES.items()]},
)
