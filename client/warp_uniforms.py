"""Uniforms and defines the warp programs take from a reference frame: its size, primary
rays and word formats (``shaders/reference.glsl``), the rays through its pixel corners
(``shaders/warp_splat.glsl``), and the blend's for a warp's settings (``shaders/warp_blend.glsl``,
``shaders/warp_glass.glsl``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rwarp.client.warp_settings import WarpSettings
from rwarp.common.camera import Camera
from rwarp.common.camera import pixel_to_ray as camera_pixel_to_ray
from rwarp.common.packed_frame import PackedFrame


def reference_uniforms(frame: PackedFrame) -> dict[str, object]:
    """The uniforms of reference.glsl for ``frame``: its size, primary rays and word formats."""
    view, proj, eye = frame.camera()
    q = frame.quantisation
    right, up, back = view[:3, :3]  # rows of the rigid view: the camera basis
    return {
        "ref_size": (frame.width, frame.height),
        "ref_pixel": (2.0 / frame.width, 2.0 / frame.height),
        "ref_eye": tuple(float(v) for v in eye),
        "ref_forward": tuple(float(v) for v in -back),
        "ref_right": tuple(float(v) for v in right / proj[0, 0]),
        "ref_up": tuple(float(v) for v in up / proj[1, 1]),
        "normal_scale": 2.0 / ((1 << q.normal_bits) - 1),
        "color_scale": 1.0 / ((1 << q.color_bits) - 1),
        "depth_step": float(q.depth_step or 0.0),
        "distance_step": float(q.distance_step or 0.0),
        "depth_shift": 23 - q.depth_mantissa,
        "distance_shift": 23 - q.distance_mantissa,
    }


def view_rays(camera: Camera, aspect: float) -> dict[str, object]:
    """The display camera's rays as the blend pass takes them (``view_*``, as ``ref_*``)."""
    view, proj = camera.view(), camera.proj(aspect)
    right, up, back = view[:3, :3]
    return {
        "view_forward": tuple(float(v) for v in -back),
        "view_right": tuple(float(v) for v in right / proj[0, 0]),
        "view_up": tuple(float(v) for v in up / proj[1, 1]),
    }


def reference_defines(frame: PackedFrame) -> dict[str, object]:
    """The defines of reference.glsl for ``frame``'s word formats and layers."""
    q = frame.quantisation
    defines: dict[str, object] = {}
    if q.depth_step is not None:
        defines["DEPTH_LOG_WORDS"] = 1
    if q.distance_step is not None:
        defines["DISTANCE_LOG_WORDS"] = 1
    if frame.smoothed:
        defines["SHADING_NORMALS"] = 1
    if frame.glass is not None:
        defines["HAS_GLASS"] = 1
    return defines


def pixel_to_ray(layers: PackedFrame) -> NDArray[np.float64]:
    """3x3 matrix taking (column, row, 1) at a reference pixel corner to its world ray."""
    view, proj, _ = layers.camera()
    return camera_pixel_to_ray(view, proj, layers.width, layers.height)


def corner_uniforms(layers: PackedFrame, view_proj: NDArray[np.float64]) -> dict[str, object]:
    """Uniforms of warp_splat.glsl for reference pixel corners (see its comment)."""
    to_ray = pixel_to_ray(layers)
    eye = layers.camera()[2]
    rays = {"origin": to_ray[:, 2], "dx": to_ray[:, 0], "dy": to_ray[:, 1]}
    uniforms: dict[str, object] = {"ref_eye": tuple(float(v) for v in eye)}
    for name, ray in rays.items():
        uniforms[f"ray_{name}"] = tuple(float(v) for v in ray)
        uniforms[f"clip_{name}"] = tuple(float(v) for v in view_proj @ np.append(ray, 0.0))
    uniforms["clip_eye"] = tuple(float(v) for v in view_proj @ np.append(eye, 1.0))
    return uniforms


def blend_defines(layers: PackedFrame, settings: WarpSettings) -> dict[str, object]:
    """The blend's defines: the method, its hole filling and, for ``full``, the search's."""
    defines: dict[str, object] = {f"METHOD_{settings.method.upper()}": 1}
    if settings.method != "stale":
        radius = 0 if settings.hole_fill == "off" else settings.fill_radius
        rule = "FILL_NEAREST" if settings.hole_fill == "nearest" else "FILL_FARTHEST"
        defines.update({"FILL_RADIUS": radius, rule: 1})
    if settings.method == "full":
        defines.update(
            {
                "MAX_STEPS": settings.steps,
                f"STEP_{settings.step_rule.upper()}": 1,
                "EARLY_EXIT": int(settings.early_exit),
                "RESTORE_DETAIL": int(settings.restore_detail and layers.smooth_normals != "off"),
                # 0: none, 1: sky beside hits, 2: the broad form of --bounded
                "EDGE_FALLBACK": settings.edge_fallback * (2 if settings.broad_edges else 1),
            }
        )
    return defines


def blend_uniforms(
    layers: PackedFrame, camera: Camera, settings: WarpSettings, width: int, height: int
) -> dict[str, object]:
    """The blend's uniforms for warping ``layers`` to ``camera`` at ``width`` x ``height``."""
    display_tan = np.array(
        [1.0 / camera.proj(width / height)[0, 0], 1.0 / camera.proj(width / height)[1, 1]]
    )
    ref_proj = layers.camera()[1]
    ref_tan = np.array([1.0 / ref_proj[0, 0], 1.0 / ref_proj[1, 1]])
    return {
        "eye": tuple(float(v) for v in camera.eye),
        "stale_scale": tuple(float(v) for v in display_tan / ref_tan),
        "threshold_chord": float(2.0 * np.sin(settings.threshold_rad / 2.0)),
        "exit_chord": float(2.0 * np.sin(settings.exit_angle(camera, height) / 2.0)),
        "max_step": float(settings.max_step_px),
        "thesis_rate": float(settings.thesis_rate),
        "max_travel": settings.travel_px(layers.width),
        **view_rays(camera, width / height),
    }
