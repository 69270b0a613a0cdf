"""Exact mesh-to-mesh minimum distance per frame."""
