"""Frame conversions of the flight package: level body (forward, right, down) <-> NED, and level body <-> camera
(x right, y down in the image, z along the optical axis) for a camera pitched down on its mount. Pure functions.

Yaw is the heading in degrees, clockwise seen from above (north = 0, east = 90); the level body frame is the
vehicle's heading frame with roll and pitch ignored, which is what velocity setpoints and the camera model use.
"""
from __future__ import annotations

import math


def body_to_ned(forward_m_s: float, right_m_s: float, yaw_deg: float) -> tuple[float, float]:
    """Rotate a level body-frame horizontal vector into north/east."""
    psi = math.radians(yaw_deg)
    c, s = math.cos(psi), math.sin(psi)
    return forward_m_s * c - right_m_s * s, forward_m_s * s + right_m_s * c


def ned_to_body(vn_m_s: float, ve_m_s: float, yaw_deg: float) -> tuple[float, float]:
    """Rotate north/east into level body forward/right."""
    psi = math.radians(yaw_deg)
    c, s = math.cos(psi), math.sin(psi)
    return vn_m_s * c + ve_m_s * s, -vn_m_s * s + ve_m_s * c


def body_to_camera(forward: float, right: float, down: float,
                   mount_pitch_down_deg: float) -> tuple[float, float, float]:
    """Level body (forward, right, down) -> camera (x right, y down, z along the optical axis)."""
    th = math.radians(mount_pitch_down_deg)
    c, s = math.cos(th), math.sin(th)
    return right, -forward * s + down * c, forward * c + down * s


def camera_to_body(x: float, y: float, z: float, mount_pitch_down_deg: float) -> tuple[float, float, float]:
    """Camera (x right, y down, z along the optical axis) -> level body (forward, right, down)."""
    th = math.radians(mount_pitch_down_deg)
    c, s = math.cos(th), math.sin(th)
    return z * c - y * s, x, z * s + y * c


__all__ = ["body_to_camera", "body_to_ned", "camera_to_body", "ned_to_body"]
