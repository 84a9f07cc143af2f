"""shapepose: monocular 3D shape retrieval and pose estimation through a disentangled embedding."""

__version__ = "0.1.0"
