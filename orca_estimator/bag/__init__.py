"""MCAP bags in rosbag2's layout: write (writer.py), read (reader.py), message definitions
(msgdef.py). No ROS import: bytes in, bytes out."""

from .reader import BagError, BagReader
from .writer import BagWriter

__all__ = ["BagError", "BagReader", "BagWriter"]
