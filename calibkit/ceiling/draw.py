"""The debug picture of :func:`calibkit.ceiling.corners.find_ceiling`: what it saw.

BGR uint8 images; pixels (x = column, y = row), 0-based.
"""

import math

import cv2
import numpy as np

from .edges import MIN_RAY_Z
from .greatcircle import circle_to_line


def circle_pixels(model, n, n_samples=721):
    """Pixels of the upper half of the great circle n (NaN where not in the image)."""
    n = np.asarray(n, float)
    n = n / np.linalg.norm(n)
    n, a, s = circle_to_line(n)
    if math.isfinite(s):
        f = np.array([s * a[0], s * a[1], 1.0]) / math.sqrt(1 + s * s)
    else:
        f = np.array([0.0, 0.0, 1.0])
    u = np.cross(n, f)
    psi = np.linspace(-math.pi / 2, math.pi / 2, n_samples)
    r = np.cos(psi)[:, None] * f + np.sin(psi)[:, None] * u
    r[r[:, 2] < MIN_RAY_Z] = np.nan
    return model.world2cam(r)  # NaN rays (below MIN_RAY_Z) project to NaN


def draw_debug(image, model, result) -> np.ndarray:
    """A BGR picture of what :func:`find_ceiling` saw: the ceiling region's outline (blue),
    the edge points used (yellow), the walls' great circles (green), the rejected candidates
    (red, thin), the corners (green disc: observed; orange ring: extrapolated, with its
    label) and the room's size. result should come from find_ceiling(..., debug=True) for
    the region and the points; without them only the lines and corners are drawn."""
    img = image.copy()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = (img.astype(np.float32) * 0.75).astype(np.uint8)
    dbg = result.debug or {}
    if dbg.get("region") is not None:
        cs, _ = cv2.findContours(dbg["region"].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cs, -1, (255, 120, 0), 1, cv2.LINE_AA)
    if dbg.get("edges_px") is not None:
        for x, y in np.rint(dbg["edges_px"]).astype(int):
            if 0 <= y < img.shape[0] and 0 <= x < img.shape[1]:
                img[y, x] = (0, 220, 255)

    def poly(n, colour, thick):
        px = circle_pixels(model, n)
        ok = np.all(np.isfinite(px), axis=1)
        seg = []
        for good, p in zip(ok, px):
            if good:
                seg.append(p)
            elif seg:
                if len(seg) > 1:
                    cv2.polylines(img, [np.rint(np.array(seg) * 16).astype(np.int32)], False, colour, thick,
                                  cv2.LINE_AA, shift=4)
                seg = []
        if len(seg) > 1:
            cv2.polylines(img, [np.rint(np.array(seg) * 16).astype(np.int32)], False, colour, thick, cv2.LINE_AA,
                          shift=4)

    for ln in result.lines:
        if not ln.wall:
            poly(ln.normal, (60, 60, 230), 1)
    for i, ln in enumerate(result.lines):
        if ln.wall:
            poly(ln.normal, (80, 230, 80), 2)
    for i, c in enumerate(result.corners):
        label = f"{i}: ({c.xyz_m[0]:.2f}, {c.xyz_m[1]:.2f}) m +-{100 * c.sigma_m:.1f} cm"
        if c.pixel is None:
            continue
        p = (int(round(c.pixel[0])), int(round(c.pixel[1])))
        if c.extrapolated:
            cv2.circle(img, p, 7, (0, 160, 255), 2, cv2.LINE_AA)
        else:
            cv2.circle(img, p, 5, (80, 230, 80), -1, cv2.LINE_AA)
        cv2.putText(img, label, (p[0] + 8, p[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    lines = [f"H = {result.height_m:.3f} m, {len(result.corners)} corner(s), "
             f"{sum(ln.wall for ln in result.lines)} wall(s), {1000 * result.seconds:.0f} ms"]
    if result.room:
        r = result.room
        lines.append(f"room {r['width_m']:.2f} x {r['length_m']:.2f} m = {r['area_m2']:.2f} m2")
    for c in result.corners:
        if c.pixel is None:
            lines.append(f"outside: ({c.xyz_m[0]:.2f}, {c.xyz_m[1]:.2f}) m +-{100 * c.sigma_m:.1f} cm")
    if result.reason:
        lines.append(result.reason[:90])
    y = img.shape[0] - 8 - 16 * (len(lines) - 1)  # the summary at the bottom left, on a dark band
    width = max(cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0] for t in lines)
    band = img[y - 14:, :width + 12]
    band[:] = (band.astype(np.float32) * 0.35).astype(np.uint8)
    for t in lines:
        cv2.putText(img, t, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        y += 16
    return img
