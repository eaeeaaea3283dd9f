"""ROS 2 nodes (they import rclpy; the core package does not)."""

import os

# A node does small matrix work at a fixed rate beside other processes, where BLAS worker
# threads only spin and contend: one thread each (set before any node imports numpy). Beside
# two busy loops an MPC solve's p90 went from 15 ms to 8 ms.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
