"""MCAP bags in rosbag2's layout: write (writer.py), read (reader.py), message definitions
(msgdef.py). No ROS import: bytes in, bytes out."""

from orca_estimator.bag.reader import BagError, BagReader
from orca_estimator.bag.writer import BagWriter

__all__ = ["BagError", "BagReader", "BagWriter"]
