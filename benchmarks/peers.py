"""Peer needle trackers that navapp's tracker is measured against (same frames, same run).

Every peer detects the needle frame by frame from the robot's kinematics alone (no
filter), places the tip by the robot's insertion depth from the entry point along the
detected model (thesis eq. 3.3-3.6), and reports ``tracked`` when it found a model,
``lost`` otherwise. All share one adaptive segmentation, so the comparison is about the
search, not the threshold: the frame mapped to 8 bits by its own 1st/99.5th
percentiles, a morphological black-hat (elliptic element 5 needle diameters wide, at
least 15 px) and a robust level (median + 4 MAD-sigmas of the black-hat, at least 8).

- :class:`OpenCVWholeFrame`: ``cv2.HoughLines`` over the whole thresholded frame
  (every angle, 1 px / 1 degree bins), then the line nearest the kinematic prior
  within the thesis' window (theta +- 15 degrees, rho +- 20 needle diameters). On a
  curved sequence it fits the chord line: a plain whole-frame line pipeline.
- :class:`SkimageBounded`: scikit-image over the thesis' parameter ranges on the
  thesis' ROI (bounding box of the prior path grown by the rho window) of the
  segmented frame:
  straight ``hough_line`` with theta in prior +- 15 degrees (0.5 degree steps) and
  peaks restricted to rho +- 20 diameters (``hough_line_peaks``); curved
  ``hough_circle`` on the skeleton of the segmented ROI for r in prior +- 10 %
  (1 % steps), peaks restricted to a, b +- 20 diameters (``hough_circle_peaks``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from navapp.geometry import PlaneGeometry
from navapp.sequence import Frame, Kinematics, ResultRow

__all__ = ["OpenCVWholeFrame", "PlanePriorPx", "SkimageBounded", "project_prior", "segment"]


@dataclass(frozen=True)
class PlanePriorPx:
    """The robot's kinematics in one frame's pixel grid (square pixels assumed)."""

    entry: np.ndarray  # (2,) column, row
    direction: np.ndarray  # (2,) unit
    radius_px: float | None
    bend_sign: int
    diameter_px: float

    def line(self) -> tuple[float, float]:
        """(rho, theta_deg) of the prior line, theta in [0, 180)."""
        theta = math.degrees(math.atan2(self.direction[1], self.direction[0])) + 90.0
        theta %= 360.0
        t = math.radians(theta)
        rho = float(self.entry[0] * math.cos(t) + self.entry[1] * math.sin(t))
        if theta >= 180.0:
            theta -= 180.0
            rho = -rho
        return rho, theta

    def centre(self) -> np.ndarray:
        n = self.bend_sign * np.array([-self.direction[1], self.direction[0]])
        return self.entry + self.radius_px * n

    def path(self, depth_px: float, n: int = 32) -> np.ndarray:
        s = np.linspace(0.0, depth_px, n)
        if self.radius_px is None:
            return self.entry + s[:, None] * self.direction
        c = self.centre()
        phi0 = math.atan2(self.entry[1] - c[1], self.entry[0] - c[0])
        phi = phi0 + self.bend_sign * s / self.radius_px
        return np.column_stack(
            [c[0] + self.radius_px * np.cos(phi), c[1] + self.radius_px * np.sin(phi)]
        )


def project_prior(kin: Kinematics, g: PlaneGeometry) -> PlanePriorPx:
    spacing = float(np.mean(g.pixel_spacing))
    entry = g.patient_to_pixel(kin.entry_point)[0][0]
    d2, _ = g.direction_to_plane(kin.direction)
    d2 = d2[0] / np.linalg.norm(d2[0])
    radius = None
    sign = 1
    if kin.curvature is not None:
        radius = kin.curvature.radius_mm / spacing
        b2, _ = g.direction_to_plane(kin.curvature.bend_direction)
        sign = 1 if (d2[0] * b2[0][1] - d2[1] * b2[0][0]) >= 0 else -1
    return PlanePriorPx(entry, d2, radius, sign, kin.needle_diameter_mm / spacing)


def segment(pixels: np.ndarray, diameter_px: float) -> np.ndarray:
    """Adaptive needle segmentation shared by the peers: uint8 0/255 mask, same shape.

    The statistics (percentiles, median, MAD) come from every 4th row and column.
    """
    lo, hi = np.percentile(pixels[::4, ::4], (1.0, 99.5))
    img = np.clip((pixels - lo) * (255.0 / max(hi - lo, 1e-6)), 0, 255).astype(np.uint8)
    k = max(15, round(5 * diameter_px) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    bh = cv2.morphologyEx(img, cv2.MORPH_BLACKHAT, kernel)
    sample = bh[::4, ::4].astype(np.float32)
    med = float(np.median(sample))
    mad = float(np.median(np.abs(sample - med))) * 1.4826
    level = max(med + 4.0 * mad, 8.0)
    return np.where(bh > level, 255, 0).astype(np.uint8)


def _row(frame: Frame, tip_px: np.ndarray | None, tangent: np.ndarray | None, ms: float):
    if tip_px is None:
        return ResultRow(frame.instance, "lost", None, None, None, ms)
    g = frame.geometry
    tip = g.pixel_to_patient(tip_px)[0]
    d = g.plane_direction_to_patient(tangent)[0]
    return ResultRow(frame.instance, "tracked", tip, np.asarray(tip_px), d / np.linalg.norm(d), ms)


def _tip_on_line(prior: PlanePriorPx, rho: float, theta_deg: float, depth_px: float):
    t = math.radians(theta_deg)
    n = np.array([math.cos(t), math.sin(t)])
    u = np.array([-n[1], n[0]])
    if u @ prior.direction < 0:
        u = -u
    foot = prior.entry - (prior.entry @ n - rho) * n
    return foot + depth_px * u, u


def _tip_on_circle(prior: PlanePriorPx, a: float, b: float, r: float, depth_px: float):
    c = np.array([a, b])
    v = prior.entry - c
    phi0 = math.atan2(v[1], v[0])
    # direction of travel: the one whose tangent at the entry agrees with the prior
    tangent_plus = np.array([-math.sin(phi0), math.cos(phi0)])
    sign = 1 if tangent_plus @ prior.direction >= 0 else -1
    phi = phi0 + sign * depth_px / r
    tip = c + r * np.array([math.cos(phi), math.sin(phi)])
    tan = sign * np.array([-math.sin(phi), math.cos(phi)])
    return tip, tan


class OpenCVWholeFrame:
    """Whole-frame segmentation + ``cv2.HoughLines``, the line nearest the kinematic prior."""

    name = "opencv-houghlines-wholeframe"

    def __init__(self, kinematics: Kinematics, votes: int = 40):
        self.kinematics = kinematics
        self.votes = votes

    def step(self, frame: Frame) -> ResultRow:
        t0 = time.perf_counter()
        prior = project_prior(self.kinematics, frame.geometry)
        depth_px = self.kinematics.depth_at(frame.instance) / float(
            np.mean(frame.geometry.pixel_spacing)
        )
        mask = segment(frame.pixels, prior.diameter_px)
        lines = cv2.HoughLines(mask, 1.0, math.pi / 180.0, self.votes)
        rho0, theta0 = prior.line()
        drho = 20.0 * prior.diameter_px
        best = None
        if lines is not None:
            rho = lines[:, 0, 0].astype(np.float64)
            theta = np.degrees(lines[:, 0, 1].astype(np.float64))
            k = np.round((theta - theta0) / 180.0)
            theta = theta - 180.0 * k
            rho = np.where(k % 2 != 0, -rho, rho)
            cost = np.abs(theta - theta0) / 15.0 + np.abs(rho - rho0) / drho
            cost[(np.abs(theta - theta0) > 15.0) | (np.abs(rho - rho0) > drho)] = np.inf
            i = int(np.argmin(cost))
            if np.isfinite(cost[i]):
                best = (float(cost[i]), float(rho[i]), float(theta[i]))
        tip = tan = None
        if best is not None:
            tip, tan = _tip_on_line(prior, best[1], best[2], depth_px)
        return _row(frame, tip, tan, (time.perf_counter() - t0) * 1e3)


class SkimageBounded:
    """scikit-image Hough over the thesis' ranges (line or circle) on the thesis' ROI."""

    name = "skimage-hough-bounded"

    def __init__(self, kinematics: Kinematics, theta_step_deg: float = 0.5, r_step: float = 0.01):
        self.kinematics = kinematics
        self.theta_step = theta_step_deg
        self.r_step = r_step

    def step(self, frame: Frame) -> ResultRow:
        from skimage.morphology import skeletonize
        from skimage.transform import hough_circle, hough_circle_peaks, hough_line, hough_line_peaks

        t0 = time.perf_counter()
        g = frame.geometry
        prior = project_prior(self.kinematics, g)
        depth_px = self.kinematics.depth_at(frame.instance) / float(np.mean(g.pixel_spacing))
        window = 20.0 * prior.diameter_px
        pts = prior.path(depth_px + 10.0)
        rows, cols = frame.pixels.shape
        c0 = max(int(pts[:, 0].min() - window), 0)
        c1 = min(int(pts[:, 0].max() + window) + 1, cols)
        r0 = max(int(pts[:, 1].min() - window), 0)
        r1 = min(int(pts[:, 1].max() + window) + 1, rows)
        tip = tan = None
        if c1 - c0 > 4 and r1 - r0 > 4:
            mask = segment(frame.pixels, prior.diameter_px)[r0:r1, c0:c1] > 0
            if prior.radius_px is None:
                rho0, theta0 = prior.line()
                thetas = np.radians(np.arange(theta0 - 15.0, theta0 + 15.0 + 1e-9, self.theta_step))
                acc, angles, dists = hough_line(mask, theta=thetas)
                # the crop's rho -> the frame's rho: rho_frame = rho_crop + c0 cos + r0 sin
                shift = c0 * np.cos(angles) + r0 * np.sin(angles)
                dist_frame = dists[:, None] + shift[None, :]
                acc = np.where(np.abs(dist_frame - rho0) <= window, acc, 0)
                if acc.max() > 0:
                    _, a_peak, d_peak = hough_line_peaks(acc, angles, dists, num_peaks=1)
                    if len(a_peak):
                        th = float(a_peak[0])
                        rho = float(d_peak[0]) + c0 * math.cos(th) + r0 * math.sin(th)
                        tip, tan = _tip_on_line(prior, rho, math.degrees(th), depth_px)
            else:
                skeleton = skeletonize(mask)
                ys, xs = np.nonzero(skeleton)
                if xs.size >= 3:
                    c = prior.centre()
                    # a canvas holding the voters and the centre window (a +- w, b +- w)
                    x_lo = int(min(xs.min() + c0, c[0] - window)) - 1
                    x_hi = int(max(xs.max() + c0, c[0] + window)) + 2
                    y_lo = int(min(ys.min() + r0, c[1] - window)) - 1
                    y_hi = int(max(ys.max() + r0, c[1] + window)) + 2
                    canvas = np.zeros((y_hi - y_lo, x_hi - x_lo), dtype=bool)
                    canvas[ys + r0 - y_lo, xs + c0 - x_lo] = True
                    radii = prior.radius_px * np.arange(0.9, 1.1 + 1e-9, self.r_step)
                    radii = np.unique(np.round(radii).astype(int))
                    acc = hough_circle(canvas, radii)
                    wy0 = int(c[1] - window) - y_lo
                    wx0 = int(c[0] - window) - x_lo
                    size = int(2 * window) + 1
                    win = np.zeros_like(acc)
                    win[:, wy0 : wy0 + size, wx0 : wx0 + size] = acc[
                        :, wy0 : wy0 + size, wx0 : wx0 + size
                    ]
                    if win.max() > 0:
                        _, cx, cy, rad = hough_circle_peaks(win, radii, total_num_peaks=1)
                        if len(cx):
                            tip, tan = _tip_on_circle(
                                prior,
                                float(cx[0] + x_lo),
                                float(cy[0] + y_lo),
                                float(rad[0]),
                                depth_px,
                            )
        return _row(frame, tip, tan, (time.perf_counter() - t0) * 1e3)
