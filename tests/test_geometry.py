"""Coordinate conversions: LPS/RAS, image planes (axial and oblique), rigid checks."""

import numpy as np
import pytest

from navapp.geometry import (
    GeometryError,
    PlaneGeometry,
    is_rigid,
    lps_to_ras,
    make_rigid,
    matrix_lps_to_ras,
    orthonormal_frame,
    ras_to_lps,
)


def oblique_plane(rows=40, columns=50):
    rot = orthonormal_frame([0.3, -0.5, 0.8], hint=[1.0, 0.2, 0.0])
    return PlaneGeometry(
        origin=np.array([-12.5, 30.0, 7.25]),
        row_direction=rot[:, 0],
        column_direction=rot[:, 1],
        pixel_spacing=(0.7, 0.4),
        rows=rows,
        columns=columns,
    )


def test_lps_ras_flip_negates_x_and_y_and_is_involution():
    p = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    assert np.allclose(lps_to_ras(p), [[-1, -2, 3], [4, -5, -6]])
    assert np.allclose(ras_to_lps(lps_to_ras(p)), p)


def test_matrix_conversion_agrees_with_point_conversion_on_oblique_transform():
    rot = orthonormal_frame([0.2, 0.9, -0.4], hint=[0.0, 0.3, 1.0])
    m_lps = make_rigid(rot, [10.0, -20.0, 35.0])
    p_lps = np.array([3.0, -7.0, 11.0])
    mapped_lps = (m_lps @ np.append(p_lps, 1.0))[:3]
    m_ras = matrix_lps_to_ras(m_lps)
    mapped_ras = (m_ras @ np.append(lps_to_ras(p_lps), 1.0))[:3]
    assert np.allclose(ras_to_lps(mapped_ras), mapped_lps)
    assert is_rigid(m_ras)


def test_dicom_pixel_formula_on_oblique_plane():
    g = oblique_plane()
    c, r = 17.0, 23.0
    expected = g.origin + c * 0.4 * g.row_direction + r * 0.7 * g.column_direction
    assert np.allclose(g.pixel_to_patient([c, r])[0], expected)
    px, off = g.patient_to_pixel(expected)
    assert np.allclose(px[0], [c, r]) and abs(off[0]) < 1e-9


def test_round_trips_pixel_plane_patient_and_off_plane_distance():
    g = oblique_plane()
    rng = np.random.default_rng(3)
    pix = rng.uniform(0, 40, size=(20, 2))
    pts = g.pixel_to_patient(pix)
    back, off = g.patient_to_pixel(pts + 2.5 * g.normal)
    assert np.allclose(back, pix) and np.allclose(off, 2.5)
    uv = g.pixel_to_plane(pix)
    assert np.allclose(g.plane_to_pixel(uv), pix)
    assert np.allclose(g.plane_to_patient(uv), pts)


def test_centre_and_from_centre_and_matrix_round_trip():
    g = oblique_plane(rows=41, columns=50)
    g2 = PlaneGeometry.from_centre(
        g.centre, g.row_direction, g.column_direction, g.pixel_spacing, 41, 50
    )
    assert np.allclose(g2.origin, g.origin)
    g3 = PlaneGeometry.from_matrix(g.pixel_to_patient_matrix(), 41, 50)
    assert np.allclose(g3.origin, g.origin) and np.allclose(g3.pixel_spacing, g.pixel_spacing)
    assert np.allclose(g3.row_direction, g.row_direction)


def test_direction_projection_splits_in_plane_and_normal_parts():
    g = oblique_plane()
    d = 0.6 * g.row_direction - 0.8 * g.normal
    inplane, normal = g.direction_to_plane(d)
    assert np.allclose(inplane[0], [0.6, 0.0]) and np.isclose(normal[0], -0.8)
    assert np.allclose(g.plane_direction_to_patient(inplane)[0], 0.6 * g.row_direction)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"row_direction": [1, 0, 0], "column_direction": [1, 0.1, 0]}, "orthogonal"),
        ({"row_direction": [0, 0, 0], "column_direction": [0, 1, 0]}, "zero"),
        ({"pixel_spacing": (0.0, 1.0)}, "spacing"),
    ],
)
def test_degenerate_planes_are_refused_with_a_reason(kwargs, message):
    base = dict(
        origin=[0, 0, 0],
        row_direction=[1, 0, 0],
        column_direction=[0, 1, 0],
        pixel_spacing=(1.0, 1.0),
        rows=4,
        columns=4,
    )
    base.update(kwargs)
    with pytest.raises(GeometryError, match=message):
        PlaneGeometry(**base)


def test_is_rigid_rejects_scaling_shear_and_reflection():
    assert is_rigid(np.eye(4))
    assert not is_rigid(np.diag([1.0, 1.0, 1.001, 1.0]))
    shear = np.eye(4)
    shear[0, 1] = 1e-3
    assert not is_rigid(shear)
    assert not is_rigid(np.diag([-1.0, 1.0, 1.0, 1.0]))
