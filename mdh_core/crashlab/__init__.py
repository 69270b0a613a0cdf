"""Crash-lab conventions: CFC filters (SAE J211 / ISO 6487), head kinematics, ISO-MME."""
