"""lfp-lightning: LFP lane-level camera-LiDAR fusion planning as a Lightning package.

Reference: "Efficient and Accurate End-to-End Lane-Level Planning via
Camera-LiDAR Fusion" (LFP), built on PHP's double-edge representation.
"""

__version__ = "0.1.0"
