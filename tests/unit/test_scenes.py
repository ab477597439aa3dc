"""Unit tests for solver_core.scenes: visibility, camera and image consistency, the
promised family shapes, determinism and pixel noise."""

import numpy as np
import pytest

from solver_core.geometry import constraint_rows, cross_matrix, trifocal_tensor
from solver_core.scenes import (
    ALL_FAMILIES,
    FAMILIES,
    FOCAL_RANGE,
    IMAGE_SIZES,
    MIN_DEPTH,
    MIN_SEGMENT_PX,
    SHIFTED_FAMILIES,
    SceneSamplingError,
    describe,
    sample_scene,
    scene_rng,
    scenes,
)

SEEDS = (0, 1, 7)


def rotation_angle(R):
    return np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))


def depths(scene, X):
    return np.stack([X @ R.T + t for R, t in zip(scene.rotations, scene.translations)],
                    axis=1)[..., 2]


def inside(scene, px):
    w, h = scene.image_size
    return np.all((px[..., 0] >= 0) & (px[..., 0] <= w) & (px[..., 1] >= 0) & (px[..., 1] <= h))


def test_family_constants():
    assert FAMILIES == ("object", "forward", "sideways") and SHIFTED_FAMILIES == ("wide",)
    assert not set(FAMILIES) & set(SHIFTED_FAMILIES)
    text = describe()
    assert all(f in text for f in ALL_FAMILIES)
    with pytest.raises(ValueError, match="unknown scene family"):
        sample_scene("aerial", scene_rng(0))


@pytest.mark.parametrize("family", ALL_FAMILIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_cameras_and_intrinsics(family, seed):
    sc = sample_scene(family, scene_rng(seed, family, 0))
    assert sc.family == family
    for R in (sc.R2, sc.R3):
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-13)
        assert abs(np.linalg.det(R) - 1) < 1e-13
    A, B, C = sc.cams
    assert np.array_equal(A, np.hstack([np.eye(3), np.zeros((3, 1))]))
    assert np.array_equal(B, np.hstack([sc.R2, sc.t2[:, None]]))
    assert np.array_equal(C, np.hstack([sc.R3, sc.t3[:, None]]))
    assert sc.image_size in IMAGE_SIZES and sc.K.shape == (3, 3, 3)
    w, h = sc.image_size
    for K, P, KP in zip(sc.K, sc.cams, sc.pixel_cams):
        f = K[0, 0]
        assert FOCAL_RANGE[0] <= f <= FOCAL_RANGE[1]
        assert np.array_equal(K, [[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
        assert np.allclose(KP, K @ P)
    # Normalised configuration: same rotations, |(t2, t3)| = 1, same directions.
    R2, t2n, R3, t3n = sc.normalised
    assert np.isclose(np.linalg.norm(np.concatenate([t2n, t3n])), 1.0)
    s = np.linalg.norm(sc.t2) / np.linalg.norm(t2n)
    assert np.allclose(sc.t2, s * t2n) and np.allclose(sc.t3, s * t3n)
    assert np.allclose(sc.tensor(), trifocal_tensor(sc.R2, sc.t2, sc.R3, sc.t3))
    # Read-only arrays: a scene is what it was drawn as.
    with pytest.raises(ValueError):
        sc.t2[0] = 1.0


@pytest.mark.parametrize("family", ALL_FAMILIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_points_visible_and_consistent(family, seed):
    sc = sample_scene(family, scene_rng(seed, family, 1))
    rng = scene_rng(seed, family, 1, 99)
    X = sc.sample_points(200, rng)
    assert X.shape == (200, 3)
    assert np.all(depths(sc, X) > MIN_DEPTH)
    lo, hi = sc.structure.depth_range
    assert np.all((X[:, 2] >= lo - 1e-9) & (X[:, 2] <= hi + 1e-9))
    px = sc.project_points(X)
    assert px.shape == (200, 3, 2) and inside(sc, px)
    x = [sc.calibrate_points(px[:, v], v) for v in range(3)]
    assert all(np.all(xv[:, 2] == 1.0) for xv in x)
    # Pixels -> normalised points are the camera's own normalised projections.
    for v, (R, t) in enumerate(zip(sc.rotations, sc.translations)):
        Xc = X @ R.T + t
        assert np.allclose(x[v], Xc / Xc[:, 2:], rtol=0, atol=1e-12)
    # Epipolar constraint of (A, B), relative to the data and E norms.
    E = cross_matrix(sc.t2) @ sc.R2
    epi = np.einsum("ni,ij,nj->n", x[1], E, x[0])
    scale = np.linalg.norm(x[1], axis=1) * np.linalg.norm(E) * np.linalg.norm(x[0], axis=1)
    assert np.max(np.abs(epi) / scale) < 1e-12
    # Trifocal PPP rows vanish on vec(T).
    T = trifocal_tensor(sc.R2, sc.t2, sc.R3, sc.t3).reshape(27)
    for i in range(0, 200, 10):
        rows = constraint_rows("PPP", (x[0][i], x[1][i], x[2][i]))
        res = np.abs(rows @ T) / (np.linalg.norm(rows, axis=1) * np.linalg.norm(T))
        assert np.max(res) < 1e-12


@pytest.mark.parametrize("family", ALL_FAMILIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_segments_visible_long_and_consistent(family, seed):
    sc = sample_scene(family, scene_rng(seed, family, 2))
    S = sc.sample_segments(60, scene_rng(seed, family, 2, 99))
    assert S.shape == (60, 2, 3)
    assert np.all(depths(sc, S.reshape(-1, 3)) > MIN_DEPTH)
    px = sc.project_segments(S)
    assert px.shape == (60, 3, 2, 2) and inside(sc, px)
    assert np.all(np.linalg.norm(px[:, :, 0] - px[:, :, 1], axis=-1) >= MIN_SEGMENT_PX)
    # Same pixels as projecting the endpoints as points.
    assert np.array_equal(px[:, :, 0], sc.project_points(S[:, 0]))
    # No 3D line nearly through a camera centre.
    d = S[:, 1] - S[:, 0]
    for c in sc.centres:
        dist = np.linalg.norm(np.cross(S[:, 0] - c, d), axis=1) / np.linalg.norm(d, axis=1)
        assert np.all(dist > 0.01 * np.linalg.norm(S[:, 0] - c, axis=1))
    lines = [sc.calibrate_lines(px[:, v], v) for v in range(3)]
    assert all(np.allclose(np.linalg.norm(l, axis=1), 1.0) for l in lines)
    # Each line passes through the calibrated images of both endpoints.
    for v in range(3):
        for e in range(2):
            xe = sc.calibrate_points(px[:, v, e], v)
            assert np.max(np.abs(np.sum(lines[v] * xe, axis=1))) < 1e-12
    T = trifocal_tensor(sc.R2, sc.t2, sc.R3, sc.t3).reshape(27)
    for i in range(0, 60, 5):
        rows = constraint_rows("LLL", (lines[0][i], lines[1][i], lines[2][i]))
        assert np.max(np.abs(rows @ T)) < 1e-12 * np.linalg.norm(T)


def family_scenes(family, n=12):
    return scenes(family, 3, n)


def direction_angles(c):
    """Angles (deg) of a centre c (in A's frame) to A's x axis and optical axis."""
    u = np.abs(c) / np.linalg.norm(c)
    return np.degrees(np.arccos(u[0])), np.degrees(np.arccos(u[2]))


def test_forward_moves_along_the_optical_axis():
    for sc in family_scenes("forward"):
        for c in sc.centres[1:]:
            assert direction_angles(c)[1] < 30
            assert c[2] > 0  # forwards, not backwards
        assert max(rotation_angle(sc.R2), rotation_angle(sc.R3)) < np.radians(15)


def test_sideways_moves_along_x():
    for sc in family_scenes("sideways"):
        c = sc.centres
        for cv in c[1:]:
            assert direction_angles(cv)[0] < 30
        assert np.sign(c[1, 0]) == np.sign(c[2, 0])  # one walking direction
        assert max(rotation_angle(sc.R2), rotation_angle(sc.R3)) < np.radians(15)


@pytest.mark.parametrize("family", ["object", "wide"])
def test_object_axes_converge_in_front(family):
    for sc in family_scenes(family):
        c = sc.centres
        axes = np.stack([R[2] for R in sc.rotations])  # optical axes in A's frame
        # Least-squares point nearest the three optical axes.
        M = sum(np.eye(3) - np.outer(a, a) for a in axes)
        b = sum((np.eye(3) - np.outer(a, a)) @ cv for a, cv in zip(axes, c))
        p = np.linalg.solve(M, b)
        along = np.einsum("vi,vi->v", p - c, axes)
        miss = np.linalg.norm((p - c) - along[:, None] * axes, axis=1)
        assert np.all(along > 2.5)
        assert np.all(miss < 0.1 * along)
        # The object (ball of points) is around that point.
        assert np.linalg.norm(p - sc.structure.centre) < 0.15 * along.mean()


def test_wide_rotates_more_than_object():
    def median_angle(family):
        return np.median([rotation_angle(R) for sc in family_scenes(family, 20)
                          for R in (sc.R2, sc.R3)])

    assert median_angle("wide") > 1.8 * median_angle("object")


def test_determinism():
    for family in ALL_FAMILIES:
        a = sample_scene(family, scene_rng(5, family, 3))
        b = sample_scene(family, scene_rng(5, family, 3))
        c = sample_scene(family, scene_rng(6, family, 3))
        for name in ("R2", "t2", "R3", "t3", "K"):
            assert np.array_equal(getattr(a, name), getattr(b, name))
        assert a.image_size == b.image_size
        assert not np.allclose(a.t2, c.t2)
        assert np.array_equal(a.sample_points(5, scene_rng(1)), b.sample_points(5, scene_rng(1)))
    s = scenes("forward", 5, 2, start=3)
    assert np.array_equal(s[0].R2, sample_scene("forward", scene_rng(5, "forward", 3)).R2)
    assert not np.allclose(s[0].t2, s[1].t2)


def test_pixel_noise():
    sc = sample_scene("object", scene_rng(11, "object", 0))
    X = sc.sample_points(2000, scene_rng(11, 1))
    clean = sc.project_points(X)
    noisy = sc.project_points(X, scene_rng(11, 2), noise_px=1.0)
    assert 0.8 < np.std(noisy - clean) < 1.2
    assert abs(np.mean(noisy - clean)) < 0.1
    S = sc.sample_segments(500, scene_rng(11, 3))
    dseg = sc.project_segments(S, scene_rng(11, 4), noise_px=1.0) - sc.project_segments(S)
    assert 0.8 < np.std(dseg) < 1.2
    with pytest.raises(ValueError, match="rng"):
        sc.project_points(X, noise_px=1.0)


def test_sampling_error_is_clear():
    sc = sample_scene("forward", scene_rng(0, "forward", 0))
    with pytest.raises(SceneSamplingError, match="forward scene: only"):
        sc.sample_points(50, scene_rng(0), max_tries=10)
    with pytest.raises(SceneSamplingError, match="segments"):
        sc.sample_segments(50, scene_rng(0), max_tries=10)
