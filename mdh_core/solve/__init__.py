"""Camera orientation and body pose: the joint estimator, smoothing, the OpenCV baseline."""
