"""Frames and geodesy (pure numpy): from a pixel and its depth to latitude, longitude, height.

The stable entry point is :func:`locate`; see docs/conventions.md for every frame.
"""

from hdmap.geo.projection import locate

__all__ = ["locate"]
