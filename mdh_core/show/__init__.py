"""Pictures: the distance-time graph, the software renderer, the animation and the overlay."""
