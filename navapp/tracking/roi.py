"""Region of interest around the expected needle path (thesis section 3.1, step 2).

The ROI is a band around the expected in-plane curve, from just before the entry
point to a little past the expected tip, whose half width grows with arc length as
the uncertainty of the expected path does (a direction error moves the path by
``s * dphi`` at arc length ``s``, a curvature error by ``s^2 dkappa / 2``).

navapp does not crop a bounding rectangle (for a diagonal needle it is mostly
tissue far from the path): it *straightens* the band. :class:`StraightBand` samples
the frame on a grid of arc length ``s`` (rows) by lateral offset ``y`` (columns)
along the expected curve with one bilinear ``cv2.remap`` (a straight band, an affine
image of the frame's grid, with one ``cv2.warpAffine`` and no per-sample maps), so
only the pixels near the path are ever read, every later stage works on a small array
whose columns are the lateral direction (a valley detector is a column shift, band
membership a comparison), and a curved band costs about what a straight one does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.frozen import build_frozen

__all__ = [
    "StraightBand",
    "band_half_width",
    "column_mask_tables",
    "lateral_offset",
    "line_lateral_coefficients",
    "line_lateral_offset",
    "sample_across",
    "straighten_band",
]


def band_half_width(
    s,
    base_mm: float,
    sigma_e: float,
    sigma_phi: float,
    sigma_kappa: float,
    n_sigma: float,
    max_mm: float,
) -> np.ndarray:
    """Half width (mm) of the band at arc lengths ``s`` (N,): base + n_sigma * path std.

    The path's lateral standard deviation at ``s`` is approximated by the independent
    sum ``sqrt(sigma_e^2 + (s sigma_phi)^2 + (s^2 sigma_kappa / 2)^2)`` (mm, rad, 1/mm).
    """
    s = np.maximum(np.asarray(s, dtype=np.float64), 0.0)
    # in place, the same operations in the same order as
    # sqrt(sigma_e^2 + (s sigma_phi)^2 + (s s sigma_kappa / 2)^2)
    var = s * sigma_phi
    var *= var
    var += sigma_e**2
    bend = 0.5 * s
    bend *= s
    bend *= sigma_kappa
    bend *= bend
    var += bend
    std = np.sqrt(var, out=var)
    std *= n_sigma
    std += base_mm
    return np.minimum(std, max_mm, out=std)


class _cached:
    """``functools.cached_property`` without its lock (Python 3.11 takes an RLock on
    every first access, a few microseconds, several times per frame): the value is
    computed once per instance and stored in its ``__dict__``, which shadows this
    non-data descriptor from then on. Bands are not shared between threads."""

    def __init__(self, func) -> None:
        self.func = func
        self.name = func.__name__
        self.__doc__ = func.__doc__

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        value = self.func(obj)
        obj.__dict__[self.name] = value
        return value


@dataclass(frozen=True, eq=False)
class StraightBand:
    """The ROI band resampled along the expected curve.

    Attributes:
        geometry: the frame's plane.
        reference, shape: the expected curve (see :mod:`navapp.tracking.curve`).
        s: (R,) arc lengths (mm) of the rows, equally spaced.
        y: (C,) lateral offsets (mm) of the columns, toward the curve's left normal,
            equally spaced.
        half_width: (R,) band half width (mm) per row; columns beyond it are context.
        all_inside: every sample lies inside the frame (the usual case: later stages
            then skip their per-sample frame checks).

    ``centre_plane``, ``tangent_plane`` ((R, 2) the curve's points, plane mm, and
    unit tangents at the rows), ``map_cols``, ``map_rows`` ((R, C) float32 frame
    pixel coordinates of every sample) and ``inside_frame`` ((R, C) bool) are
    computed on first use: a straight band samples the frame with one affine warp
    and never needs them when it lies inside the frame.
    """

    geometry: PlaneGeometry
    reference: Reference
    shape: ArcShape
    s: np.ndarray
    y: np.ndarray
    half_width: np.ndarray
    all_inside: bool = False

    @classmethod
    def _of(cls, geometry, reference, shape, s, y, half_width, all_inside) -> StraightBand:
        """``StraightBand(...)`` without ``__init__`` (:func:`build_frozen`; one or two
        bands per frame)."""
        return build_frozen(
            cls,
            geometry=geometry,
            reference=reference,
            shape=shape,
            s=s,
            y=y,
            half_width=half_width,
            all_inside=all_inside,
        )

    @_cached
    def step_s(self) -> float:
        return float(self.s[1] - self.s[0])

    @_cached
    def step_y(self) -> float:
        return float(self.y[1] - self.y[0])

    @property
    def is_straight(self) -> bool:
        return self.shape.kappa == 0.0

    def sample(self, image: np.ndarray) -> np.ndarray:
        """(R, C) float32 bilinear samples of ``image`` (the frame's pixels); edge-replicated.

        A straight band is an affine image of the frame's grid: one ``cv2.warpAffine``
        (same bilinear weights as ``cv2.remap``), no per-sample maps.
        """
        image = np.ascontiguousarray(image, dtype=np.float32)
        if self.is_straight:
            # positional arguments: the binding parses them faster than keywords
            return cv2.warpAffine(
                image,
                self._pixel_affine,
                (len(self.y), len(self.s)),
                None,
                cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                cv2.BORDER_REPLICATE,
            )
        return cv2.remap(
            image, self.map_cols, self.map_rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    @_cached
    def centre_plane(self) -> np.ndarray:
        return self.shape.points_plane(self.reference, self.s)

    @_cached
    def tangent_plane(self) -> np.ndarray:
        return self.shape.tangents_plane(self.reference, self.s)

    @property
    def _pixel_affine(self) -> np.ndarray:
        """(2, 3) frame pixel (column, row) of strip (column, row) indices, straight bands."""
        sr, sc = self.geometry.pixel_spacing
        pose = self.__dict__.get("_pose_first")  # straighten_band's, when it made the band
        if pose is None:
            pose = self.shape.pose_plane(self.reference, float(self.s[0]))
        u0, v0, tu, tv = pose
        dy, ds, y0 = self.step_y, self.step_s, float(self.y[0])
        # one flat list reshaped: numpy parses a nested list more slowly
        return np.array(
            (
                -tv * dy / sc,
                tu * ds / sc,
                (u0 - y0 * tv) / sc,
                tu * dy / sr,
                tv * ds / sr,
                (v0 + y0 * tu) / sr,
            )
        ).reshape(2, 3)

    @_cached
    def map_cols(self) -> np.ndarray:
        return self._maps[0]

    @_cached
    def map_rows(self) -> np.ndarray:
        return self._maps[1]

    @_cached
    def _maps(self) -> tuple[np.ndarray, np.ndarray]:
        sr, sc = self.geometry.pixel_spacing
        centre, tang = self.centre_plane, self.tangent_plane
        # float32 from the start (the maps are float32 for cv2.remap anyway); the left
        # normal is (-tangent_v, tangent_u)
        y32 = self.y.astype(np.float32)[None, :]
        # y * (per-row step) + per-row start, in place (float32 sums commute exactly)
        cols = y32 * (-tang[:, 1:2] / sc).astype(np.float32)
        cols += (centre[:, 0:1] / sc).astype(np.float32)
        rows = y32 * (tang[:, 0:1] / sr).astype(np.float32)
        rows += (centre[:, 1:2] / sr).astype(np.float32)
        return cols, rows

    @_cached
    def inside_frame(self) -> np.ndarray:
        """(R, C) bool: the sample lies inside the frame."""
        if self.all_inside:
            return np.ones((len(self.s), len(self.y)), dtype=bool)
        g = self.geometry
        cols, rows = self.map_cols, self.map_rows
        return (cols >= 0) & (cols <= g.columns - 1) & (rows >= 0) & (rows <= g.rows - 1)

    def band_mask(self, extra_mm: float = 0.0) -> np.ndarray:
        """(R, C) bool: inside the band widened by ``extra_mm`` (and inside the frame)."""
        mask = self._abs_y[None, :] <= (self.half_width + extra_mm)[:, None]
        return mask if self.all_inside else mask & self.inside_frame

    def masks_by_table(
        self, tables: tuple[np.ndarray, np.ndarray], extra_mm: float, every: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``band_mask()`` and, on every ``every``-th row, the rest of the frame outside
        ``band_mask(extra_mm)`` with its first and last ``k`` columns cleared, from :func:`column_mask_tables` ``tables`` of this band's
        column count and that ``k``: the same masks, each row copied from a table.

        The columns ``y = j step`` (``|j| <= n``, :func:`straighten_band`'s) are symmetric
        and ``|y|`` grows away from the centre, so a row's mask only depends on how many
        of ``|y|``'s distinct values lie within its half width (one ``searchsorted``):
        a gather of table rows instead of a broadcast comparison of every sample.
        """
        inside_t, ring_t = tables
        n = len(self.y) // 2
        # 0, step, 2 step, ... ascending: |y| of both halves (y[n - j] = -y[n + j] exactly)
        half = self.y[n:]
        inside = inside_t.take(half.searchsorted(self.half_width, side="right"), axis=0)
        ring = ring_t.take(
            half.searchsorted(self.half_width[::every] + extra_mm, side="right"), axis=0
        )
        if not self.all_inside:
            inside &= self.inside_frame
            ring &= self.inside_frame[::every]
        return inside, ring

    @_cached
    def _abs_y(self) -> np.ndarray:
        return np.abs(self.y)

    @_cached
    def centre_local(self) -> tuple[np.ndarray, np.ndarray]:
        """Points (R, 2) and unit tangents (R, 2) of the band's curve at the rows, reference coordinates."""
        return self.shape.points_local(self.s), self.shape.tangents_local(self.s)

    def to_local(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Reference coordinates (N, 2) mm of strip positions (fractional row, column indices)."""
        rows = np.asarray(rows)
        cols = np.asarray(cols)
        if self.is_straight:
            return self.to_local_h(rows, cols)[:2].T  # (N, 2), a view of the (3, N) product
        # integer indices times a float are float64 already (the same values as
        # converting first)
        if cols.dtype.kind not in "iu":
            cols = cols.astype(np.float64, copy=False)
        y = self.y[0] + cols * self.step_y
        out = np.empty((len(y), 2))
        if rows.dtype.kind in "iu":
            centre, tang = self.centre_local
            centre, tang = centre[rows], tang[rows]
        else:
            s = self.s[0] + rows.astype(np.float64) * self.step_s
            centre = self.shape.points_local(s)
            tang = self.shape.tangents_local(s)
        out[:, 0] = centre[:, 0] - y * tang[:, 1]
        out[:, 1] = centre[:, 1] + y * tang[:, 0]
        return out

    def to_local_h(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """:meth:`to_local` of a straight band as homogeneous rows (3, N): x, y and ones."""
        if not self.is_straight:
            raise ValueError("to_local_h needs a straight band")
        # the line's points (s cos phi, e + s sin phi) plus y along its normal, with
        # s = s0 + row ds and y = y0 + column dy: one affine map of (row, column, 1)
        c, sn = math.cos(self.shape.phi), math.sin(self.shape.phi)
        ds, dy = self.step_s, self.step_y
        s0, y0 = float(self.s[0]), float(self.y[0])
        a = np.array(
            (
                ds * c,
                -dy * sn,
                s0 * c - y0 * sn,
                ds * sn,
                dy * c,
                s0 * sn + y0 * c + self.shape.e,
                0.0,
                0.0,
                1.0,
            )
        ).reshape(3, 3)  # one flat list reshaped: numpy parses a nested list more slowly
        h = np.empty((3, len(cols)))
        h[0] = rows
        h[1] = cols
        h[2] = 1.0
        return a @ h

    def lateral_of(self, other: ArcShape) -> np.ndarray:
        """(R,) lateral offset (mm, strip columns' axis) of ``other`` at each row's arc length.

        Approximates ``other``'s point at the same arc length by its closest point
        to the row's normal line, which is exact for equal shapes and good to second
        order in the difference of direction.
        """
        if self.is_straight and other.kappa == 0.0:
            return line_lateral_offset(self.shape, other, self.s)
        centre, tang = self.centre_local
        return lateral_offset(centre, tang, other, self.s)


def column_mask_tables(n_half: int, edge: int) -> tuple[np.ndarray, np.ndarray]:
    """Row tables (n_half + 2, 2 n_half + 1) bool for :meth:`StraightBand.masks_by_table`.

    Row ``m`` of the first: the columns ``|j| < m`` (``j = -n_half .. n_half``, the
    centre at ``n_half``); of the second: ``|j| >= m`` and at least ``edge`` columns
    from both ends.
    """
    n_cols = 2 * n_half + 1
    rank = np.abs(np.arange(n_cols) - n_half)
    m = np.arange(n_half + 2)[:, None]
    inside = rank[None, :] < m
    ring = rank[None, :] >= m
    if edge > 0:
        ring[:, :edge] = False
        ring[:, -edge:] = False
    return inside, ring


def line_lateral_offset(base: ArcShape, other: ArcShape, s: np.ndarray) -> np.ndarray:
    """:func:`lateral_offset` of the line ``other`` from the line ``base`` at arc lengths
    ``s`` (R,) mm, in closed form: for two lines it is affine in ``s``,
    ``intercept + slope * s`` (:func:`line_lateral_coefficients`).
    """
    intercept, slope = line_lateral_coefficients(base, other)
    return intercept + slope * np.asarray(s, dtype=np.float64)


def line_lateral_coefficients(base: ArcShape, other: ArcShape) -> tuple[float, float]:
    """(intercept mm, slope) of :func:`line_lateral_offset`: the offset at arc length ``s``
    is ``intercept + slope * s`` (also as Python floats, value for value the same).

    With ``d = phi_other - phi_base`` and ``de = e_other - e_base``: across the base's
    normal the offset is ``de cos(phi_base) + s sin d``, along its tangent
    ``de sin(phi_base) + s (cos d - 1)``, and the slide back onto the normal line
    multiplies the latter by ``sin d``.
    """
    d = other.phi - base.phi
    de = other.e - base.e
    sd, cd = math.sin(d), math.cos(d)
    return de * (math.cos(base.phi) - math.sin(base.phi) * sd), sd * (2.0 - cd)


def lateral_offset(
    centre: np.ndarray, tangent: np.ndarray, other: ArcShape, s: np.ndarray
) -> np.ndarray:
    """(R,) lateral offset (mm) of ``other`` from a curve's points ``centre`` (R, 2) with
    unit ``tangent`` (R, 2) (reference coordinates) at arc lengths ``s`` (R,).

    See :meth:`StraightBand.lateral_of`.
    """
    pts = other.points_local(s)
    d = pts - centre
    along = d[:, 0] * tangent[:, 0] + d[:, 1] * tangent[:, 1]  # np.sum(axis=1) of two
    across = d[:, 1] * tangent[:, 0] - d[:, 0] * tangent[:, 1]
    # slide along ``other`` by -along to come back onto the row's normal line
    t_other = other.tangents_local(s)
    cross = t_other[:, 1] * tangent[:, 0] - t_other[:, 0] * tangent[:, 1]
    return across - along * cross


def sample_across(
    image: np.ndarray,
    geometry: PlaneGeometry,
    reference: Reference,
    shape: ArcShape,
    s: np.ndarray,
    lateral: np.ndarray,
    step_mm: float,
    n_half: int,
    curve_local: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """What a band along ``shape`` would give, read only where needed.

    The band (:func:`straighten_band`) has rows at arc lengths ``s`` (R,) and columns
    ``k step_mm`` for ``|k| <= n_half``; this returns its values at the fractional
    lateral positions ``lateral`` (R, K) mm, linearly interpolated across its columns
    (exactly as :meth:`StraightBand.sample` then interpolating the strip's columns),
    sampling only the two columns around each position. NaN outside the band's
    columns or the frame. ``image`` (h, w) float32 contiguous. ``curve_local``: the
    caller's ``shape.points_local(s)`` and ``shape.tangents_local(s)`` (each (R, 2)),
    when it has them already.
    """
    if curve_local is None:
        centre = shape.points_plane(reference, s)
        tang = shape.tangents_plane(reference, s)
    else:
        # reference coordinates to plane mm: one rotation (and the entry point)
        tx, ty = float(reference.tangent[0]), float(reference.tangent[1])
        rot_t = np.array([[tx, ty], [-ty, tx]])
        centre = curve_local[0] @ rot_t + reference.point
        tang = curve_local[1] @ rot_t
    pos = (lateral + n_half * step_mm) / step_mm
    c0f = np.floor(pos)
    ok = (c0f >= 0) & (c0f < 2 * n_half)
    f = pos - c0f
    k = np.clip(c0f, 0, 2 * n_half - 1) - n_half
    y = np.concatenate([k * step_mm, (k + 1) * step_mm], axis=1)
    y32 = y.astype(np.float32)
    sr, sc = geometry.pixel_spacing
    cols = (centre[:, 0:1] / sc).astype(np.float32) + y32 * (-tang[:, 1:2] / sc).astype(np.float32)
    rows = (centre[:, 1:2] / sr).astype(np.float32) + y32 * (tang[:, 0:1] / sr).astype(np.float32)
    vals = cv2.remap(image, cols, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    n = lateral.shape[1]
    v = vals[:, :n] * (1.0 - f) + vals[:, n:] * f
    inside = (
        (cols >= 0) & (cols <= geometry.columns - 1) & (rows >= 0) & (rows <= geometry.rows - 1)
    )
    ok &= inside[:, :n] & inside[:, n:]
    v[~ok] = np.nan
    return v


def straighten_band(
    geometry: PlaneGeometry,
    reference: Reference,
    shape: ArcShape,
    s_start_mm: float,
    s_end_mm: float,
    half_width,
    context_mm: float,
    step_mm: float,
    step_s_mm: float | None = None,
) -> StraightBand | None:
    """Resample the band ``|y| <= half_width(s)`` (plus ``context_mm`` each side) along ``shape``.

    ``half_width`` maps arc lengths (N,) mm to half widths (N,) mm; columns are
    ``step_mm`` apart in ``y``. Returns None when
    the band misses the frame. ``step_s_mm`` (default ``step_mm``) sets the rows'
    spacing separately: the needle varies slowly along its length.
    """
    ds = step_mm if step_s_mm is None else float(step_s_mm)
    if s_end_mm - s_start_mm < 2 * ds:
        return None
    s = _row_grid(s_start_mm, s_end_mm + 0.5 * ds, ds)
    widths = np.asarray(half_width(s), dtype=np.float64)
    y_max = float(widths.max()) + context_mm
    n_half = math.ceil(y_max / step_mm)
    y = _column_grid(n_half, step_mm)
    sr, sc = geometry.pixel_spacing
    last_c, last_r = geometry.columns - 1, geometry.rows - 1
    y0, y1 = float(y[0]), float(y[-1])
    pose_first = None
    if shape.kappa == 0.0:
        # a straight band is a parallelogram: its four corners bound it
        all_inside = True
        for s_row in (float(s[0]), float(s[-1])):
            u, v, tu, tv = pose = shape.pose_plane(reference, s_row)
            if pose_first is None:
                pose_first = pose  # the first row's pose, for the band's pixel affine
            for y_end in (y0, y1):
                col, row = (u - y_end * tv) / sc, (v + y_end * tu) / sr
                all_inside &= 0 <= col <= last_c and 0 <= row <= last_r
    else:
        # the samples of a row lie on a segment: its two ends bound them all
        centre = shape.points_plane(reference, s)
        tang = shape.tangents_plane(reference, s)
        y_ends = np.array([y0, y1])
        ends_c = (centre[:, 0:1] - y_ends * tang[:, 1:2]) / sc
        ends_r = (centre[:, 1:2] + y_ends * tang[:, 0:1]) / sr
        all_inside = bool(
            ends_c.min() >= 0
            and ends_c.max() <= last_c
            and ends_r.min() >= 0
            and ends_r.max() <= last_r
        )
    band = StraightBand._of(geometry, reference, shape, s, y, widths, all_inside)
    # the spacings step_s and step_y would compute, kept per grid (the same floats)
    band.__dict__["step_s"] = _row_spacing(s, s_start_mm, ds)
    band.__dict__["step_y"] = _column_spacing(n_half, step_mm)
    if pose_first is not None:
        band.__dict__["_pose_first"] = pose_first  # the same call's result, kept
    if shape.kappa != 0.0:
        # the curve's points and tangents at the rows, computed above: the band's own
        # (the same calls on the same inputs) instead of computing them again
        band.__dict__["centre_plane"] = centre
        band.__dict__["tangent_plane"] = tang
    if not all_inside and not band.inside_frame.any():
        return None
    return band


#: rows of the kept row grids (:func:`_row_grid`); longer bands take their own arange
_ROW_GRID_ROWS = 2048


@lru_cache(maxsize=16)
def _long_row_grid(start: float, step: float) -> np.ndarray:
    """``np.arange(start, ..., step)`` of ``_ROW_GRID_ROWS`` values, read-only."""
    grid = np.arange(start, start + (_ROW_GRID_ROWS - 0.5) * step, step)[:_ROW_GRID_ROWS]
    grid.flags.writeable = False
    return grid


def _row_grid(start: float, stop: float, step: float) -> np.ndarray:
    """``np.arange(start, stop, step)`` (``step > 0``), read-only: a prefix of one grid kept
    per (start, step). numpy fills an arange as ``start + i * delta`` from its first two
    values, whatever the stop, and its length is ``ceil((stop - start) / step)``: the same
    values as a new arange."""
    n = math.ceil((stop - start) / step)
    grid = _long_row_grid(start, step)
    if not 0 < n <= len(grid):
        return np.arange(start, stop, step)
    return grid[:n]


def _row_spacing(s: np.ndarray, start: float, step: float) -> float:
    """``float(s[1] - s[0])`` of ``s = _row_grid(start, ..., step)`` (two values or more),
    from the kept grid it is a prefix of when it is one (every prefix has its spacing)."""
    if len(s) <= _ROW_GRID_ROWS:
        return _long_row_spacing(start, step)
    return float(s[1] - s[0])


@lru_cache(maxsize=16)
def _long_row_spacing(start: float, step: float) -> float:
    """``float(grid[1] - grid[0])`` of ``_long_row_grid(start, step)``."""
    grid = _long_row_grid(start, step)
    return float(grid[1] - grid[0])


@lru_cache(maxsize=64)
def _column_spacing(n_half: int, step: float) -> float:
    """``float(y[1] - y[0])`` of ``_column_grid(n_half, step)``, kept with it."""
    y = _column_grid(n_half, step)
    return float(y[1] - y[0])


@lru_cache(maxsize=64)
def _column_grid(n_half: int, step: float) -> np.ndarray:
    """``np.arange(-n_half, n_half + 1) * step`` (2 n_half + 1,), read-only, kept: the band's
    lateral columns, one of a few per sequence."""
    y = np.arange(-n_half, n_half + 1) * step
    y.flags.writeable = False
    return y
