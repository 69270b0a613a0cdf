"""Named tolerances that several modules share, with their units.

Every other threshold lives beside the code that uses it."""


#: A rotation matrix is accepted when ||R^T R - I||_max is below this (dimensionless).
ROTATION_ORTHONORMAL_TOL = 1e-6
#: Minimum number of point correspondences for a camera orientation (PnP).
MIN_POINTS_PNP = 4
#: Minimum number of targets for a single-camera body pose (6DoF).
MIN_POINTS_6DOF = 4
#: Minimum number of triangulated targets for the two-step rigid fit.
MIN_POINTS_RIGID_FIT = 3
#: Warn when two cameras used for 3-D tracking are less than this apart (deg); the paper: 20.
MIN_STEREO_ANGLE_DEG = 20.0

#: Two target layouts are the same up to a rigid motion (a self-symmetry of a body's targets) when
#: every target lands this close to its image target, mm (CMM lists are good to ~0.1-0.3 mm; at
#: 1-3 m and 800-2000 px focal length 1 mm is 0.3-2 px, below the pose search's inlier distances).
SYMMETRY_TOL_MM = 1.0
