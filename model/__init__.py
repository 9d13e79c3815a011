"""The robot model: its URDF and constants, and the plain-float planar chain built from them."""
