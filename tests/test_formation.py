"""Tests of auv_formation_env.core.formation (designation vectors, spec §4.5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env.core.formation import FORMATION_SHAPES, formation_offsets
from auv_formation_env.core.paths import Circle, reference

CENTRED = ("line_abreast", "column", "wedge", "diamond", "circle")
N_RANGE = range(1, 65)


def pairwise_min(xy: np.ndarray) -> float:
    if len(xy) < 2:
        return math.inf
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(xy), 1)].min())


def test_shape_names() -> None:
    assert FORMATION_SHAPES == ("paper", "none", "line_abreast", "column", "wedge", "diamond", "circle")


@pytest.mark.parametrize("shape", FORMATION_SHAPES)
def test_counts_dtype_heading_and_determinism(shape: str) -> None:
    for n in N_RANGE:
        off = formation_offsets(shape, n, 12.5)
        assert off.shape == (n, 3)
        assert off.dtype == np.float64
        assert off.flags.c_contiguous
        np.testing.assert_array_equal(off[:, 2], 0.0)
        assert np.all(np.isfinite(off))
        np.testing.assert_array_equal(off, formation_offsets(shape, n, 12.5))


@pytest.mark.parametrize("shape", CENTRED)
def test_centroid_on_path_point_and_min_distance(shape: str) -> None:
    spacing = 12.5
    for n in N_RANGE:
        xy = formation_offsets(shape, n, spacing)[:, :2]
        np.testing.assert_allclose(xy.mean(axis=0), 0.0, atol=1e-12 * spacing * n)
        assert pairwise_min(xy) >= 0.99 * spacing, (shape, n)


@pytest.mark.parametrize("shape", [s for s in FORMATION_SHAPES if s != "none"])
def test_slots_are_distinct(shape: str) -> None:
    for n in N_RANGE:
        xy = formation_offsets(shape, n, 7.0)[:, :2]
        assert len(np.unique(xy.round(9), axis=0)) == n, (shape, n)


def test_paper_offsets() -> None:
    np.testing.assert_array_equal(
        formation_offsets("paper", 3, 99.0), [[0.0, 100.0, 0.0], [0.0, 0.0, 0.0], [0.0, 150.0, 0.0]]
    )
    ext = formation_offsets("paper", 9, 1.0)
    np.testing.assert_array_equal(ext[:, 1], [100, 0, 150, 50, 200, 250, 300, 350, 400])
    np.testing.assert_array_equal(ext[:, 0], 0.0)
    np.testing.assert_array_equal(formation_offsets("paper", 2, 1.0)[:, 1], [100, 0])
    np.testing.assert_array_equal(formation_offsets("paper", 1, 1.0), [[0.0, 100.0, 0.0]])
    lateral = formation_offsets("paper", 64, 1.0)[:, 1]
    assert len(set(lateral)) == 64 and np.all(lateral % 50 == 0)


def test_none_is_all_zero() -> None:
    np.testing.assert_array_equal(formation_offsets("none", 5, 10.0), np.zeros((5, 3)))


def test_line_abreast_and_column() -> None:
    np.testing.assert_array_equal(
        formation_offsets("line_abreast", 4, 10.0)[:, :2], [[0, -15], [0, -5], [0, 5], [0, 15]]
    )
    np.testing.assert_array_equal(formation_offsets("column", 3, 10.0)[:, :2], [[10, 0], [0, 0], [-10, 0]])
    np.testing.assert_array_equal(formation_offsets("line_abreast", 1, 10.0), np.zeros((1, 3)))


def test_wedge_layout() -> None:
    s = 10.0
    off = formation_offsets("wedge", 5, s)[:, :2]
    raw = np.array([[0, 0], [-s, -s], [-s, s], [-2 * s, -2 * s], [-2 * s, 2 * s]])  # apex, then rows
    np.testing.assert_allclose(off, raw - raw.mean(axis=0), atol=1e-12)
    assert off[0, 0] == off[:, 0].max()  # agent 0 leads at the apex
    assert off[1, 1] < off[0, 1] < off[2, 1]  # odd agents to port (-y), even to starboard (+y)
    assert pairwise_min(off) == pytest.approx(math.sqrt(2) * s)


def test_diamond_layout() -> None:
    s = 10.0
    h = s / math.sqrt(2.0)
    off = formation_offsets("diamond", 4, s)[:, :2]
    np.testing.assert_allclose(off, [[h, 0], [0, -h], [0, h], [-h, 0]], atol=1e-12)  # front, port, stbd, back
    np.testing.assert_allclose(np.linalg.norm(off[[0, 1]] - off[[1, 3]], axis=1), s)  # lattice neighbours
    np.testing.assert_array_equal(formation_offsets("diamond", 1, s), np.zeros((1, 3)))
    # complete rings (4 points at r = h, 8 at r = sqrt(5) h, 4 at r = 3 h) are centred already
    for n, radii in ((12, [1.0] * 4 + [math.sqrt(5)] * 8), (16, [1.0] * 4 + [math.sqrt(5)] * 8 + [3.0] * 4)):
        r = np.linalg.norm(formation_offsets("diamond", n, s)[:, :2], axis=1)
        np.testing.assert_allclose(r, np.array(radii) * h, rtol=1e-12)


def test_circle_layout() -> None:
    s = 10.0
    np.testing.assert_array_equal(formation_offsets("circle", 1, s), np.zeros((1, 3)))
    for n in (2, 3, 6, 17, 64):
        off = formation_offsets("circle", n, s)[:, :2]
        r = np.linalg.norm(off, axis=1)
        np.testing.assert_allclose(r, r[0], rtol=1e-12)  # one circle
        chord = 2 * r[0] * math.sin(math.pi / n)
        assert chord == pytest.approx(s, rel=1e-12)  # neighbours one spacing apart
        assert pairwise_min(off) == pytest.approx(chord, rel=1e-12)
        assert off[0, 0] > 0 and off[0, 1] == 0.0  # agent 0 in front
        assert off[1, 1] > 0  # then towards starboard
    np.testing.assert_allclose(
        np.linalg.norm(formation_offsets("circle", 64, s)[0, :2]), s * 64 / (2 * math.pi), rtol=2e-3
    )


def test_explicit_arrays() -> None:
    two = [[1.0, 2.0], [3.0, -4.0]]
    np.testing.assert_array_equal(formation_offsets(two, 2, 5.0), [[1, 2, 0], [3, -4, 0]])
    three = np.array([[1.0, 2.0, 0.1], [3.0, -4.0, -0.2]])
    out = formation_offsets(three, 2, 5.0)
    np.testing.assert_array_equal(out, three)
    out[0, 0] = 99.0
    assert three[0, 0] == 1.0  # a copy, not a view of the input
    np.testing.assert_array_equal(formation_offsets(((0, 1), (2, 3)), 2, 5.0)[:, :2], [[0, 1], [2, 3]])


@pytest.mark.parametrize(
    "formation, match",
    [
        (np.zeros((3, 2)), r"formation array must have shape \(n_agents, 2\) or \(n_agents, 3\) = \(2, 2\|3\)"),
        (np.zeros((2, 4)), "formation array must have shape"),
        (np.zeros(2), "formation array must have shape"),
        ([[0.0, math.nan], [1.0, 2.0]], "formation array must contain only finite values"),
        ([[0.0, math.inf], [1.0, 2.0]], "finite"),
        ([["a", "b"], ["c", "d"]], "formation must be one of"),
        (None, "formation"),
    ],
)
def test_explicit_array_errors(formation: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        formation_offsets(formation, 2, 5.0)  # type: ignore[arg-type]


def test_name_and_argument_errors() -> None:
    with pytest.raises(ValueError, match="unknown formation 'triangle'; allowed names: paper, none, line_abreast"):
        formation_offsets("triangle", 3, 10.0)
    for spacing in (0.0, -1.0, math.nan, math.inf, "10", True, None):
        with pytest.raises(ValueError, match="formation_spacing must be a finite number > 0"):
            formation_offsets("wedge", 3, spacing)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_agents must be an int >= 1, got 0"):
        formation_offsets("wedge", 0, 10.0)
    for bad in (2.0, "3", True, None):
        with pytest.raises(TypeError, match="n_agents must be an int"):
            formation_offsets("wedge", bad, 10.0)  # type: ignore[arg-type]
    assert formation_offsets("WEDGE", np.int64(3), np.float32(10.0)).shape == (3, 3)


@settings(max_examples=60, deadline=None)
@given(
    shape=st.sampled_from(CENTRED),
    n=st.integers(min_value=1, max_value=40),
    spacing=st.floats(min_value=0.5, max_value=500.0),
)
def test_geometry_property(shape: str, n: int, spacing: float) -> None:
    xy = formation_offsets(shape, n, spacing)[:, :2]
    np.testing.assert_allclose(xy.mean(axis=0), 0.0, atol=1e-11 * spacing * n)
    assert pairwise_min(xy) >= 0.99 * spacing
    # the layout scales with spacing
    np.testing.assert_allclose(xy, formation_offsets(shape, n, 1.0)[:, :2] * spacing, atol=1e-12 * spacing * n)


def test_offsets_rotate_with_the_path_tangent() -> None:
    """Slots sit at R(psi_d) l around the path point: column slots stay on the circle's tangent."""
    c = Circle()
    off = formation_offsets("column", 3, 20.0)  # l_x = 20, 0, -20 (m)
    theta = np.full((1, 3), 100.0)
    eta, _, _ = reference(c, theta, 1.0, 0.0, off)
    p, dp, *_ = c.derivatives(theta)
    tangent = dp / np.linalg.norm(dp, axis=-1, keepdims=True)
    np.testing.assert_allclose(eta[..., :2], p + off[:, :1] * tangent, atol=1e-12)
    np.testing.assert_allclose(eta[0, :, :2].mean(axis=0), p[0, 1], atol=1e-12)  # centroid on the path point
