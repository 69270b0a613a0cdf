"""Frames and transforms (closed form), the OpenCV camera model, the Blender camera mapping, triangulation."""
