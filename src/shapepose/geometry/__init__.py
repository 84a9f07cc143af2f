"""Rotations, camera, SO(3) grids and the bin-and-delta codecs."""
