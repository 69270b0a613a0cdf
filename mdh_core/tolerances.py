"""Named numeric tolerances and thresholds, in one place, with their units."""

#: A rotation matrix is accepted when ||R^T R - I||_max is below this (dimensionless).
ROTATION_ORTHONORMAL_TOL = 1e-6
#: Quaternion norms within this of 1 are accepted from files (dimensionless).
QUATERNION_NORM_TOL = 1e-6
#: Points whose spread perpendicular to their best-fit line is below this are collinear (mm).
COLLINEAR_SPREAD_MM = 1e-3
#: Minimum number of point correspondences for a camera orientation (PnP).
MIN_POINTS_PNP = 4
#: Minimum number of targets for a single-camera body pose (6DoF).
MIN_POINTS_6DOF = 4
#: Minimum number of triangulated targets for the two-step rigid fit.
MIN_POINTS_RIGID_FIT = 3
#: Observations with a reprojection residual above this are rejected as mis-tracked (px).
OUTLIER_RESIDUAL_PX = 3.0
#: Warn when two cameras used for 3-D tracking are less than this apart (deg); the paper: 20.
MIN_STEREO_ANGLE_DEG = 20.0
#: Levenberg-Marquardt stops when the step is below this (rad for rotations, mm for translations).
LM_STEP_TOL = 1e-10
#: Maximum Levenberg-Marquardt iterations per frame.
LM_MAX_ITER = 30

# --- mdh_core.camera ----------------------------------------------------------------------
#: The last row of K must equal (0, 0, 1) within this (dimensionless).
K_LAST_ROW_TOL = 1e-9
#: The skew entries K[0, 1] and K[1, 0] must be 0 within this (px); OpenCV ignores them.
K_SKEW_TOL_PX = 1e-9
#: Undistortion stops iterating for a point once its re-distorted position is within
#: this of the measured one (px).
UNDISTORT_CONVERGED_PX = 1e-10
#: After iterating, a point whose re-projected position is farther than this from the
#: measured pixel (no convergence, outside the invertible region of the model) is NaN (px).
UNDISTORT_MAX_RESIDUAL_PX = 1e-6
#: Newton iterations for undistortion (quadratic convergence: typically 3 to 6 are used).
UNDISTORT_MAX_ITER = 50
#: Step halvings tried per Newton iteration when the full step does not reduce the residual.
UNDISTORT_MAX_HALVINGS = 12

# --- mdh_core.detectors -------------------------------------------------------------------
#: A coarse NCC search runs first when the search radius is at least this, px.
COARSE_SEARCH_MIN_RADIUS_PX = 1.0
#: When the coarse NCC search of correlation_advanced finds no peak with the whole square
#: template, it is retried over the target's disc only, of this many radii (as the seed search).
COARSE_MASK_RADII = 1.2
#: Template half-size = ceil(TEMPLATE_RADIUS_FACTOR * radius + TEMPLATE_MARGIN_PX), px.
TEMPLATE_RADIUS_FACTOR = 1.25
TEMPLATE_MARGIN_PX = 2.0
#: correlation_advanced: Gauss-Newton iterations at most, and the step below which it stops
#: (px for the translation, px per px for the 2x2 part).
LK_MAX_ITER = 20
LK_STEP_TOL_PX = 1e-3
LK_STEP_TOL_AFFINE = 1e-3
#: correlation_advanced: Marquardt damping of the Gauss-Newton normal matrix (dimensionless).
#: It does not move the solution (the fixed point is where the gradient vanishes), it only
#: guards against nearly singular directions (a very thin, strongly tilted target).
LK_DAMPING = 1e-3
#: correlation_advanced: template pixels with a gradient below this fraction of the largest
#: carry no geometric information and are skipped (speed).
LK_GRADIENT_FRACTION = 0.03
#: correlation_advanced: the fitted 2x2 part may not change its singular values by more
#: than this factor from the start value (else the fit diverged).
LK_MAX_AFFINE_CHANGE = 2.0
#: centre_of_gravity / quadrant_symmetry: window radius = factor * radius + margin, px.
COG_WINDOW_FACTOR = 1.3
COG_WINDOW_MARGIN_PX = 1.5
SYM_WINDOW_FACTOR = 1.25
SYM_WINDOW_MARGIN_PX = 1.0
#: centre_of_gravity: pixels count with weight (threshold - I) where the threshold lies this
#: fraction of the contrast away from the background level (dimensionless).
COG_THRESHOLD_FRACTION = 0.05
#: centre_of_gravity / quadrant_symmetry: iterations at most and the convergence step, px.
ITER_MAX = 20
ITER_STEP_TOL_PX = 2e-4
#: A window needs at least this contrast (max - min) to hold a target (DN).
MIN_CONTRAST_DN = 1e-3

# --- mdh_core.tracker ---------------------------------------------------------------------
#: A re-acquired target must be at least this many of its radii away from every target
#: already measured in the same frame (else it latched onto a neighbour).
MIN_SEPARATION_RADII = 1.0
#: The reference quality of a target (for ``quality_drop``) is the median of its last this many
#: accepted qualities.
REFERENCE_QUALITY_FRAMES = 5
#: Default ``quality_drop`` per algorithm (quality in [0, 1]); missing: the test is off. 0.03 is
#: ~10x the frame-to-frame quality scatter on noisy synthetic targets, and rejected every
#: measurement biased by more than 0.02 px by a sliding edge (tests/test_tracker.py).
DEFAULT_QUALITY_DROP = {"correlation_advanced": 0.03, "quadrant_symmetry": 0.03, "centre_of_gravity": 0.03}
#: A lost target is re-acquired (within ``coast_frames``) only with a quality at most this fraction
#: of ``quality_drop`` below its reference: a target emerging from behind an airbag edge is
#: partly covered for a few frames, and those measurements are biased by up to 0.25 px at
#: quality drops of 0.015-0.025 (synthvideo occluder cases, seeds 0-3, correlation_advanced);
#: an uncovered target's quality returns to within ~0.001 of its reference there.
REACQUIRE_DROP_FRACTION = 1.0 / 3.0
#: correlation_advanced: a steadily tracked target is first measured with this search radius,
#: which skips the coarse NCC search (speed); on failure the full radius is tried.
FAST_SEARCH_RADIUS_PX = 0.9
#: ... used when the last prediction error was below this, px.
FAST_PATH_MAX_ERROR_PX = 0.5
#: A fitted similarity whose scale lies outside this range (dimensionless) is implausible for a
#: rigid body between two frames a few ms apart (neighbours nearly coincident or mis-measured):
#: the mean shift of the neighbours is used instead.
NEIGHBOUR_SCALE_RANGE = (0.7, 1.4)
#: A seed whose untilted model, measured from the click, reaches this quality is accepted without
#: the hypothesis search (speed: ~0.05 s a seed with a known radius, ~0.3 s without; rendered
#: synthetic targets reach 0.99, Blender-rendered car targets 0.99-0.998, head targets on the
#: curved head 0.97-0.985).
SEED_ACCEPT_QUALITY = 0.98
#: A seed refined from a hypothesis may end this far beyond ``seed_search_radius_px`` from the
#: click, px (the detectors' own allowance for the final subpixel step).
SEED_REFINE_SLACK_PX = 0.5
#: Fast motion: a steadily tracked target (3 consecutive measurements) not found around its
#: prediction is searched around its constant-acceleration prediction when its last
#: acceleration is at least this, px/frame^2, ...
ACCEL_FALLBACK_MIN_PX = 0.5
#: ... with the search radius grown by this many times that acceleration (on the compressed
#: synthetic crash, 18 px/frame and 4.4 px/frame^2, the change of acceleration between frames
#: stays below ~0.95 times the acceleration once it is above 1 px/frame^2), ...
ACCEL_RADIUS_FACTOR = 1.0
#: ... to at most this radius, px.
ACCEL_MAX_RADIUS_PX = 12.0
#: Neighbour gate: a measurement of a lost, just seeded or re-acquired target, or one from a
#: retry or a widened search, is rejected (no row: a false lock) when
#: at least NEIGHBOUR_GATE_MIN neighbours of the same owner are measured in this frame and in the
#: target's last frame, and the position they predict (their similarity) lies farther than
#: NEIGHBOUR_GATE_PX + NEIGHBOUR_GATE_PER_FRAME_PX * (frames since the last measurement - 1)
#: from it, px. On the exact tracks of the compressed crash (18 px/frame) that prediction is off
#: by at most 0.59 px one frame on, 1.7 px three frames on, 4.3 px ten frames on; another
#: target's pattern lies at least two card radii (~10 px) away.
NEIGHBOUR_GATE_MIN = 2
NEIGHBOUR_GATE_PX = 1.5
NEIGHBOUR_GATE_PER_FRAME_PX = 0.5

# --- mdh_core.distance --------------------------------------------------------------------
#: A BVH distance at or below this triggers an intersection test (mm); intersecting surfaces
#: then report exactly 0. Well above the round-off of a triangle distance, far below any
#: meaningful clearance.
CONTACT_CHECK_MM = 1e-6
#: Squared lengths below this are treated as zero in the brute-force segment tests (mm^2).
DISTANCE_BRUTE_EPS_MM2 = 1e-18

# --- mdh_core.mesh ------------------------------------------------------------------------
#: A mesh whose largest bounding-box side is below this is probably in metres (mm).
#: (A head is ~200 mm, a steering wheel ~400 mm; in metres they are 0.2 and 0.4.)
METRES_EXTENT_BELOW_MM = 5.0
#: A mesh whose largest side is in [METRES_EXTENT_BELOW_MM, this) is probably in inches (mm).
#: (A head is ~8 in, a steering wheel ~15 in.)
INCHES_EXTENT_BELOW_MM = 40.0
#: A face whose area is at or below this is degenerate and is dropped (mm^2).
DEGENERATE_FACE_AREA_MM2 = 1e-12

# --- mdh_core.synthcase -------------------------------------------------------------------
#: A target is visible only this far inside the image border (px).
SYNTHCASE_IMAGE_MARGIN_PX = 10.0
#: A target is visible when its normal is within this of the direction to the camera (deg).
SYNTHCASE_MAX_VIEW_ANGLE_DEG = 75.0
#: Seeds are moved from the true first position by a random offset of at most this (px).
SEED_OFFSET_MAX_PX = 1.5
#: The head ellipsoid is inflated by this factor when testing whether it hides a car target
#: (conservative: a target grazing the head outline would not be trackable either).
HEAD_OCCLUSION_INFLATE = 1.10
#: Ideal (undistorted) normalised coordinates beyond this multiple of the image half-size are
#: treated as outside: guards against polynomial distortion folding far points into the image.
IDEAL_EXTENT_FACTOR = 1.5

# --- mdh_core.synthvideo ------------------------------------------------------------------
#: A target patch reaches this many PSF sigmas beyond the carrier (dimensionless).
PATCH_REACH_SIGMAS = 4.0
#: A target is absent from the truth when the image border comes within its carrier radius +
#: this + 3 blur sigmas of its centre, or something drawn after it (the head, the occluder, a
#: nearer target's carrier) within its pattern radius + this + 3 blur sigmas (px).
COVER_MARGIN_PX = 2.0
#: A target is also absent from the truth when a template matcher's window cannot fit in the
#: image: radius TRACK_WINDOW_FACTOR * pattern radius + TRACK_WINDOW_MARGIN_PX around the centre
#: (the tracker's correlation_advanced window is ~1.77 r + 6.8 px, plus a seed search of 4 px).
TRACK_WINDOW_FACTOR = 1.8
TRACK_WINDOW_MARGIN_PX = 11.0

# --- mdh_core.cfc -------------------------------------------------------------------------
#: Samples closer than this fraction of the median period to the expected time are uniform.
UNIFORM_SAMPLING_TOL = 1e-3
#: Two samples further apart than this many median periods start a new contiguous run.
GAP_FACTOR = 1.5
#: Contiguous runs shorter than this (samples) cannot be filtered; they are dropped with a warning.
MIN_RUN_SAMPLES = 4
#: Rotation vectors relative to the run's mean orientation must stay below this (deg), far from
#: the 180 deg branch cut of the logarithm.
MAX_ROTATION_FROM_MEAN_DEG = 150.0

# --- mdh_core.kinematics ------------------------------------------------------------------
#: Below this rotation angle (rad) the right Jacobian uses its series expansion.
SMALL_ANGLE_RAD = 1e-6

# --- mdh_core.calibrate_panel -------------------------------------------------------------
#: Views whose pattern edges are wider than this (10 %..90 % rise, px) are rejected as blurred.
#: OpenCV's documentation calls < ~3 px sharp; real hand-held views reach 3.5 px.
BLUR_MAX_EDGE_WIDTH_PX = 5.0
#: Views with a detected point closer than this to the image border are rejected as partial
#: (the sub-pixel window would be cut by the border), px.
BORDER_MARGIN_PX = 3.0
#: cornerSubPix half window by default = this fraction of the view's smallest corner spacing
#: (px), within [SUBPIX_MIN_HALF_WINDOW_PX, SUBPIX_MAX_HALF_WINDOW_PX]: a window reaching the
#: next parallel grid line biases the corner (OpenCV's samples use a fixed 11 px half window,
#: which doubles the RMS error on its own 640x480 stereo images; see docs/calibration.md).
SUBPIX_WINDOW_FRACTION = 0.35
SUBPIX_MIN_HALF_WINDOW_PX = 2
SUBPIX_MAX_HALF_WINDOW_PX = 15
#: cornerSubPix stopping criteria (iterations, px): OpenCV's samples.
SUBPIX_MAX_ITER = 30
SUBPIX_EPS_PX = 0.01
#: At least this many accepted views are needed for a calibration.
MIN_VIEWS = 3
#: A ChArUco view needs at least this many corners (homography initialisation and a
#: meaningful pose).
MIN_CHARUCO_CORNERS = 6
#: A view whose RMS error exceeds this factor times the median of the views is flagged as
#: suspect in the report (it is rejected only with ``max_view_rms_px``).
SUSPECT_VIEW_FACTOR = 3.0
#: Warn when fewer than this fraction of the coverage cells hold a detected point.
COVERAGE_WARN_CELLS = 0.6
#: Warn when the farthest point from the image centre reaches less than this fraction of the
#: half diagonal: the distortion at the image corners is then extrapolated.
COVERAGE_WARN_RADIUS = 0.8
#: Stereo bundle adjustment: stopping tolerance on the cost (relative) and the step (scaled).
PANEL_BA_FTOL = 1e-10
PANEL_BA_XTOL = 1e-10
#: Stereo bundle adjustment: at most this many residual evaluations.
PANEL_BA_MAX_NFEV = 200
#: Relative poses within this angle (deg) count as agreeing when resolving grid flips.
FLIP_VOTE_DEG = 3.0

# --- mdh_core.calibrate_wand --------------------------------------------------------------
#: Blob pixels are those brighter than background + this fraction of (peak - background).
BALL_THRESHOLD_FRACTION = 0.5
#: A frame without this much contrast (peak - background) in 8-bit grey levels (scaled for
#: deeper images) has no lit ball.
BALL_MIN_CONTRAST = 20.0
#: Blob area limits, px (smaller: noise; larger: a reflection or a lamp).
BALL_MIN_AREA_PX = 3
BALL_MAX_AREA_PX = 5000
#: Centroid window = blob bounding box grown by this factor of its half size plus 2 px.
BALL_WINDOW_GROW = 1.0
#: Frames used at least (per camera pair for the essential matrix; in total for the bundle).
MIN_WAND_FRAMES = 20
#: RANSAC threshold of the essential matrix, px (converted with the mean focal length).
ESSENTIAL_RANSAC_PX = 1.0
#: A frame's ball correspondence is ambiguous (wand along an epipolar line) when the better
#: assignment's Sampson error is not below this fraction of the other's.
AMBIGUITY_RATIO = 0.25
#: Outlier frames: reprojection error above max(OUTLIER_FLOOR_PX, OUTLIER_SIGMAS * robust
#: sigma of the residuals), or wand length off by more than OUTLIER_SIGMAS * robust sigma of
#: the lengths (robust sigma = 1.4826 * median absolute deviation).
OUTLIER_FLOOR_PX = 0.5
OUTLIER_SIGMAS = 5.0
#: ... and the length limit is at least this fraction of the nominal length (dimensionless).
OUTLIER_LENGTH_FLOOR = 0.005
#: Bundle rounds (adjust, reject outliers, adjust again) at most.
MAX_BUNDLE_ROUNDS = 3
#: least_squares stopping tolerances (relative cost change, scaled step).
WAND_BA_FTOL = 1e-10
WAND_BA_XTOL = 1e-10
#: least_squares: at most this many residual evaluations per bundle round.
WAND_BA_MAX_NFEV = 100

# --- mdh_core.validate --------------------------------------------------------------------
#: True distances within this of their minimum count as "at the minimum": where they span
#: several frames (a part the head rests against, a flat approach) the time of the minimum is
#: a window, and the estimated time is scored against that window (mm).
MIN_TIME_TIE_MM = 0.05

# --- synthetic.check ----------------------------------------------------------------------
#: Rows whose apparent radius is below this are skipped (detectors need a few px), px.
MIN_RADIUS_PX = 2.5

# --- synthetic.meshes ---------------------------------------------------------------------
#: Finite-difference step for surface normals of the radial head function (mm).
NORMAL_FD_STEP_MM = 1e-3

# --- synthetic.scene ----------------------------------------------------------------------
#: A target counts as visible only with its centre this far inside the image beyond its
#: apparent radius (px).
SCENE_IMAGE_MARGIN_PX = 4.0
#: ... and its normal within this of the direction to the camera (deg).
SCENE_MAX_VIEW_ANGLE_DEG = 60.0
#: A mesh hit counts as occluding when it is this much nearer than the target point (mm).
OCCLUSION_EPS_MM = 0.05
#: Head targets keep this angular distance from the nose, chin and ear bumps (deg).
BUMP_CLEARANCE_DEG = 8.0
#: Smallest gap between neighbouring head target cards (mm).
CARD_GAP_MM = 3.0
