"""Frame names and the one place where the OpenCV/Blender camera axis flip is defined.

Frames (see docs/contract.md): ``car`` (vehicle frame of the CMM reference targets),
a body's own frame (e.g. ``head``), and ``cam_<id>`` (OpenCV camera frame:
x right, y down, z along the optical axis).

Blender's camera frame (``blcam``) has x right, y up and looks down -z.
"""

import numpy as np

CAR = "car"

#: T_cvcam_from_blcam: maps Blender-camera coordinates to OpenCV-camera coordinates.
#: It is its own inverse, so it is also T_blcam_from_cvcam.
T_CVCAM_FROM_BLCAM = np.diag([1.0, -1.0, -1.0, 1.0])
T_BLCAM_FROM_CVCAM = T_CVCAM_FROM_BLCAM


def blender_matrix_world_from_T_world_from_cvcam(T_world_from_cvcam):
    """Blender ``camera.matrix_world`` for an OpenCV camera pose.

    Parameters
    ----------
    T_world_from_cvcam : array-like, shape (4, 4)
        Pose of the OpenCV camera in the world (``car``) frame, mm.

    Returns
    -------
    T_world_from_blcam : ndarray, shape (4, 4)
    """
    return np.asarray(T_world_from_cvcam, dtype=float) @ T_CVCAM_FROM_BLCAM


def T_world_from_cvcam_from_blender_matrix_world(T_world_from_blcam):
    """Inverse of :func:`blender_matrix_world_from_T_world_from_cvcam`."""
    return np.asarray(T_world_from_blcam, dtype=float) @ T_BLCAM_FROM_CVCAM
