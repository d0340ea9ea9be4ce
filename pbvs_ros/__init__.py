"""pbvs_ros: position-based visual servoing after Martinet, Daucher, Gallice & Dhome."""

__version__ = "0.1.0"
