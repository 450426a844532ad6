"""
Switching MPC path tracking for center-articulated vehicles under slip (Nayl et al., 2012).

The modules of this package are free of ROS: they take and return numpy arrays and plain
floats. The rclpy nodes in :mod:`lhd_smpc.nodes` only convert messages and delegate here.
"""

__version__ = '0.1.0'
