"""Target models, subpixel detectors and the drift-free tracker."""
