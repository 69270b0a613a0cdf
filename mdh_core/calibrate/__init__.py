"""Camera calibration: panel (chessboard, circles, ChArUco), stereo, wand."""
