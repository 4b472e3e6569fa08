"""Layer 1: pure pose and camera math (torch and NumPy). OpenCV convention, camera-to-world."""

from .camera import (
    DISTORTION_MODELS,
    PinholeCamera,
    backproject,
    camera_rays,
    distort_normalized,
    project,
    project_distorted,
    scaled_size,
    warp_depth,
)
from .poses import (
    c2w_to_tensor,
    const_speed_guess,
    interpolate_poses,
    inv_se3,
    opencv_to_opengl,
    pose_from_tum,
    pose_to_tum,
    quat_to_rotmat,
    rotation_angle_deg,
    rotmat_to_quat,
    se3_exp,
    so3_exp,
    tensor_to_c2w,
)

__all__ = [
    "DISTORTION_MODELS", "PinholeCamera", "backproject", "c2w_to_tensor", "camera_rays",
    "const_speed_guess", "distort_normalized", "interpolate_poses", "inv_se3", "opencv_to_opengl",
    "pose_from_tum", "pose_to_tum", "project", "project_distorted", "quat_to_rotmat",
    "rotation_angle_deg", "rotmat_to_quat", "scaled_size", "se3_exp", "so3_exp", "tensor_to_c2w",
    "warp_depth",
]
