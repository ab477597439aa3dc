"""Seeded, realistic three-view scene distributions (for anchor building, benchmarks and
robust estimation).

Every scene is in normal form: A = [I|0], B = [R2|t2], C = [R3|t3], world = camera A's
frame, x_cam = R X + t, y down, z along A's optical axis. Translations keep world units
(`ThreeViewScene.normalised` gives t2, t3 scaled by 1/|(t2, t3)|).

Intrinsics: one camera takes all three views, so K is the same for A, B and C: focal
length f ~ U(800, 1200) px, square pixels, zero skew, principal point (w/2, h/2), image
size (w, h) drawn from 640x480, 1024x768, 1280x720, 1920x1080. Pixels lie in [0,w]x[0,h].

Families (`describe()` prints the ranges from the constants the sampler uses):
  object    three cameras on a sphere of radius 3..10 around an object (+-10 % per
            camera), B and C 5..30 deg from A (in different directions), each aiming at the
            centre with <= 2 deg aim jitter and +-10 deg roll; points fill a ball of
            radius 0.1..0.25 x the sphere radius around the centre.
  forward   driving: steps of 0.5..2 units along the optical axis (lateral sd 5 %,
            vertical sd 2 %), yaw rate +-5 deg/frame, pitch +-1 and roll +-0.5 deg/frame;
            street of ground (camera height 1.2..2), facades 3..12 left/right and a far
            wall at 30..40; points 60 % on those planes, 40 % free in front of them,
            depth 3..40 in A.
  sideways  walking past a scene: steps of 0.3..1.5 along +-x (y sd 8 %, z sd 12 %),
            yaw +-3, pitch +-1.5, roll +-1 deg/frame; ground (eye height 1.4..1.8) and a
            facade 8..20 ahead tilted +-20 deg; points 60 % on planes, depth 3..20 in A.
            (Offsets of the motion direction are normal, clipped at 3 sd.)
  wide      (SHIFTED_FAMILIES; never used to build anchors) object-centric with 15..75 deg
            separations (2.5x object's), +-20 deg roll and 3 deg aim jitter.
B is the second frame of the sequence A, B, C. A scene is redrawn (inside sample_scene)
when its centres are nearly collinear (sine of the angle BAC < 0.005: a degenerate
trifocal configuration) or when too few random points or segments are visible.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from .geometry import centres_independent, rotation_about_axis, trifocal_tensor

__all__ = [
    "ALL_FAMILIES",
    "FAMILIES",
    "FOCAL_RANGE",
    "IMAGE_SIZES",
    "MIN_DEPTH",
    "MIN_SEGMENT_PX",
    "PointModel",
    "RobustInstance",
    "SHIFTED_FAMILIES",
    "SceneSamplingError",
    "ThreeViewScene",
    "describe",
    "pose_errors_deg",
    "robust_instance",
    "sample_scene",
    "scene_rng",
    "scenes",
]

FAMILIES = ("object", "forward", "sideways")
SHIFTED_FAMILIES = ("wide",)
ALL_FAMILIES = FAMILIES + SHIFTED_FAMILIES

IMAGE_SIZES = ((640, 480), (1024, 768), (1280, 720), (1920, 1080))
FOCAL_RANGE = (800.0, 1200.0)

MIN_DEPTH = 0.5          # scene units in front of every camera
MIN_SEGMENT_PX = 40.0    # shortest segment image, in every view (a line detector's)
# Segment's 3D line at least this fraction of its endpoints' distance from every centre:
# a line nearly through a centre images to a badly conditioned line.
MIN_LINE_CLEARANCE = 0.02
# Sine of the angle at A between AB and AC below which a scene is redrawn.
MIN_NONCOLLINEAR = 0.005
# Probe of sample_scene: a scene must accept this share of random candidates.
_PROBE = 400
_MIN_POINT_RATE = 0.05
_MIN_SEGMENT_RATE = 0.02
_SCENE_TRIES = 100

_OBJECT = {
    "sphere_radius": (3.0, 10.0), "radius_jitter": 0.1, "separation_deg": (5.0, 30.0),
    "roll_deg": 10.0, "aim_jitter_deg": 2.0, "object_radius": (0.1, 0.25),
}
_WIDE = {**_OBJECT, "separation_deg": (15.0, 75.0), "roll_deg": 20.0, "aim_jitter_deg": 3.0}
_FORWARD = {
    "step": (0.5, 2.0), "lateral_sd": 0.05, "vertical_sd": 0.02, "yaw_rate_deg": 5.0,
    "yaw_sd_deg": 0.5, "pitch_step_deg": 1.0, "roll_step_deg": 0.5, "mount_pitch_deg": 3.0,
    "mount_roll_deg": 2.0, "height": (1.2, 2.0), "facade_offset": (3.0, 12.0),
    "far_wall": (30.0, 40.0), "depth": (3.0, 40.0), "free_fraction": 0.4,
}
_SIDEWAYS = {
    "step": (0.3, 1.5), "vertical_sd": 0.08, "forward_sd": 0.12, "yaw_step_deg": 3.0,
    "pitch_step_deg": 1.5, "roll_step_deg": 1.0, "mount_pitch_deg": 3.0,
    "mount_roll_deg": 2.0, "height": (1.4, 1.8), "facade_depth": (8.0, 20.0),
    "facade_tilt_deg": 20.0, "depth": (3.0, 20.0), "free_fraction": 0.4,
}
_SPECS = {"object": _OBJECT, "forward": _FORWARD, "sideways": _SIDEWAYS, "wide": _WIDE}


class SceneSamplingError(RuntimeError):
    """A scene could not supply the requested points or segments within its try budget."""


def describe() -> str:
    """One line per family: what it models and the ranges its sampler draws from."""
    what = {
        "object": "object-centric: cameras on a sphere aiming at its centre, ball of points",
        "forward": "driving: motion along the optical axis, street of ground/facades",
        "sideways": "walking: motion along the camera x axis, ground and a facade",
        "wide": "shifted (no anchors): object-centric with wider baselines and rotations",
    }
    lines = [f"intrinsics: f ~ U{FOCAL_RANGE} px (same for the 3 views), square pixels, "
             f"zero skew, principal point at the image centre, size from {IMAGE_SIZES}"]
    for fam in ALL_FAMILIES:
        ranges = ", ".join(f"{k}={v}" for k, v in _SPECS[fam].items())
        lines.append(f"{fam}: {what[fam]}; {ranges}")
    return "\n".join(lines)


def scene_rng(seed: int, *keys) -> np.random.Generator:
    """Generator for (seed, *keys); str keys enter as crc32 of their UTF-8 bytes, ints as
    themselves (non-negative). scene_rng(s, family, i) is scene i of family with seed s."""
    entropy = [int(seed)]
    for k in keys:
        entropy.append(zlib.crc32(k.encode()) if isinstance(k, str) else int(k))
    return np.random.default_rng(entropy)


# ----------------------------------------------------------------------------------
# The scene
# ----------------------------------------------------------------------------------


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PointModel:
    """Where a scene's 3D points live, in camera A's frame.

    Volumetric (centre is not None): uniform in the ball (centre, radius). Otherwise
    rays through uniform pixels of A meet the planes (rows n, d with n . X = d); a point
    lies on the first plane hit, or with probability free_fraction uniformly in depth
    between depth_range[0] and that hit (cars, poles, trees in front of the facades).
    Points whose depth in A falls outside depth_range are rejected.
    """

    depth_range: tuple[float, float]
    planes: np.ndarray = None
    free_fraction: float = 0.0
    centre: np.ndarray | None = None
    radius: float = 0.0

    def __post_init__(self):
        planes = np.zeros((0, 4)) if self.planes is None else self.planes
        object.__setattr__(self, "planes", _frozen(planes).reshape(-1, 4))
        if self.centre is not None:
            object.__setattr__(self, "centre", _frozen(self.centre))
        object.__setattr__(self, "depth_range", tuple(float(z) for z in self.depth_range))


@dataclass(frozen=True, eq=False)
class ThreeViewScene:
    """A realistic calibrated three-view scene in normal form, with per-view intrinsics
    K (3, 3, 3) and image_size (w, h) shared by the views. Immutable (arrays read-only);
    compare scenes field by field with np.array_equal."""

    family: str
    R2: np.ndarray
    t2: np.ndarray
    R3: np.ndarray
    t3: np.ndarray
    K: np.ndarray
    image_size: tuple[int, int]
    structure: PointModel

    def __post_init__(self):
        for name in ("R2", "t2", "R3", "t3", "K"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        object.__setattr__(self, "image_size", tuple(int(s) for s in self.image_size))

    # -- cameras ---------------------------------------------------------------------

    @property
    def rotations(self) -> np.ndarray:
        """(3, 3, 3): I, R2, R3."""
        return np.stack([np.eye(3), self.R2, self.R3])

    @property
    def translations(self) -> np.ndarray:
        """(3, 3): 0, t2, t3."""
        return np.stack([np.zeros(3), self.t2, self.t3])

    @property
    def cams(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The three calibrated 3x4 cameras A = [I|0], B = [R2|t2], C = [R3|t3]."""
        return tuple(np.hstack([R, t[:, None]])
                     for R, t in zip(self.rotations, self.translations))

    @property
    def pixel_cams(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """K_v @ P_v: the cameras in pixel coordinates."""
        return tuple(K @ P for K, P in zip(self.K, self.cams))

    @property
    def centres(self) -> np.ndarray:
        """(3, 3): camera centres -R_v^T t_v in A's frame (A's is the origin)."""
        return -np.einsum("vji,vj->vi", self.rotations, self.translations)

    @property
    def normalised(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R2, t2/s, R3, t3/s) with s = |(t2, t3)|: the scale-free configuration."""
        s = np.sqrt(self.t2 @ self.t2 + self.t3 @ self.t3)
        return self.R2, self.t2 / s, self.R3, self.t3 / s

    def tensor(self) -> np.ndarray:
        """The true trifocal tensor (geometry.trifocal_tensor, world units)."""
        return trifocal_tensor(self.R2, self.t2, self.R3, self.t3)

    # -- projection ------------------------------------------------------------------

    def _camera_coords(self, X) -> np.ndarray:
        """(m, 3) points -> (m, 3 views, 3) coordinates in each camera's frame."""
        return np.einsum("vij,mj->mvi", self.rotations, X) + self.translations[None]

    def _pixels(self, Xc) -> np.ndarray:
        """(m, 3, 3) camera coordinates -> (m, 3, 2) pixels."""
        x = np.einsum("vij,mvj->mvi", self.K, Xc)
        with np.errstate(divide="ignore", invalid="ignore"):
            return x[..., :2] / x[..., 2:3]

    def _visible(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(mask (m,), pixels (m, 3, 2)): in front of all views and inside all images."""
        Xc = self._camera_coords(X)
        px = self._pixels(Xc)
        w, h = self.image_size
        with np.errstate(invalid="ignore"):
            inside = ((px[..., 0] >= 0) & (px[..., 0] <= w)
                      & (px[..., 1] >= 0) & (px[..., 1] <= h))
        return np.all((Xc[..., 2] > MIN_DEPTH) & inside, axis=1), px

    def project_points(self, X, rng=None, noise_px=0.0) -> np.ndarray:
        """(n, 3) points -> (n, 3 views, 2) pixels, plus N(0, noise_px^2) per coordinate
        (noise_px > 0 needs rng)."""
        X = np.asarray(X, dtype=float)
        px = self._pixels(self._camera_coords(X.reshape(-1, 3))).reshape(*X.shape[:-1], 3, 2)
        return _add_noise(px, rng, noise_px)

    def project_segments(self, S, rng=None, noise_px=0.0) -> np.ndarray:
        """(n, 2, 3) segment endpoints -> (n, 3 views, 2 endpoints, 2) pixels, noise added
        to each endpoint independently."""
        S = np.asarray(S, dtype=float)
        px = self.project_points(S.reshape(-1, 2, 3))          # (n, 2, 3, 2)
        return _add_noise(np.swapaxes(px, -3, -2), rng, noise_px)

    def calibrate_points(self, px, view: int) -> np.ndarray:
        """(..., 2) pixels of `view` -> (..., 3) normalised homogeneous points K^-1 [u,v,1]
        (third coordinate 1)."""
        px = np.asarray(px, dtype=float)
        Kinv = np.linalg.inv(self.K[view])
        h = np.concatenate([px, np.ones(px.shape[:-1] + (1,))], axis=-1)
        x = h @ Kinv.T
        return x / x[..., 2:3]

    def calibrate_lines(self, segments_px, view: int) -> np.ndarray:
        """(..., 2 endpoints, 2) pixel segments of `view` -> (..., 3) unit-norm normalised
        lines through the calibrated endpoints (l = x1 x x2 / |x1 x x2|)."""
        x = self.calibrate_points(segments_px, view)
        l = np.cross(x[..., 0, :], x[..., 1, :])
        return l / np.linalg.norm(l, axis=-1, keepdims=True)

    # -- sampling --------------------------------------------------------------------

    def _candidates(self, m, rng):
        """m candidate points of the point model: (X (m, 3), plane index or -1, ok mask)."""
        s = self.structure
        if s.centre is not None:
            g = rng.standard_normal((m, 3))
            g /= np.linalg.norm(g, axis=1, keepdims=True)
            X = s.centre + s.radius * np.cbrt(rng.random(m))[:, None] * g
            return X, np.full(m, -1), np.ones(m, dtype=bool)
        w, h = self.image_size
        K = self.K[0]
        d = np.stack([(rng.uniform(0, w, m) - K[0, 2]) / K[0, 0],
                      (rng.uniform(0, h, m) - K[1, 2]) / K[1, 1], np.ones(m)], axis=1)
        nd = d @ s.planes[:, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = s.planes[:, 3] / nd
        t = np.where((nd > 1e-12) & (t > 0), t, np.inf)
        idx = np.argmin(t, axis=1)
        z_hit = t[np.arange(m), idx]
        lo, hi = s.depth_range
        free = rng.random(m) < s.free_fraction
        u = rng.random(m)
        z = np.where(free, lo + u * (np.minimum(z_hit, hi) - lo), z_hit)
        ok = np.isfinite(z) & (z >= lo) & (z <= hi)
        z = np.where(ok, z, lo)
        return z[:, None] * d, np.where(free, -1, idx), ok

    def _draw_points(self, m, rng) -> np.ndarray:
        X, _, ok = self._candidates(m, rng)
        vis, _ = self._visible(X)
        return X[ok & vis]

    def _draw_segments(self, m, rng) -> np.ndarray:
        X1, idx, ok = self._candidates(m, rng)
        u = rng.standard_normal((m, 3))
        on = idx >= 0
        # Segments of plane points stay on their plane (facade edges, road markings).
        n = self.structure.planes[np.maximum(idx, 0), :3] if len(self.structure.planes) \
            else np.zeros((m, 3))
        u = np.where(on[:, None], u - np.sum(u * n, axis=1, keepdims=True) * n, u)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        X2 = X1 + (X1[:, 2] * rng.uniform(0.1, 0.5, m))[:, None] * u
        vis1, px1 = self._visible(X1)
        vis2, px2 = self._visible(X2)
        with np.errstate(invalid="ignore"):
            long = np.all(np.linalg.norm(px1 - px2, axis=-1) >= MIN_SEGMENT_PX, axis=1)
        clear = np.ones(m, dtype=bool)
        for c in self.centres:
            a, b = X1 - c, X2 - c
            dist = np.linalg.norm(np.cross(a, X2 - X1), axis=1) / np.linalg.norm(X2 - X1, axis=1)
            far = np.maximum(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1))
            clear &= dist >= MIN_LINE_CLEARANCE * far
        keep = ok & vis1 & vis2 & long & clear
        return np.stack([X1[keep], X2[keep]], axis=1)

    def _rejection(self, draw, n, rng, max_tries, what):
        got, count, tried = [], 0, 0
        while count < n and tried < max_tries:
            m = min(max_tries - tried, max(256, 20 * (n - count)))
            batch = draw(m, rng)
            tried += m
            got.append(batch)
            count += len(batch)
        if count < n:
            raise SceneSamplingError(
                f"{self.family} scene: only {count} of {n} {what} visible in all three "
                f"views after {tried} candidates (max_tries={max_tries})")
        shape = (0, 3) if what == "points" else (0, 2, 3)
        return np.concatenate(got, axis=0)[:n] if got else np.zeros(shape)

    def sample_points(self, n: int, rng, max_tries: int | None = None) -> np.ndarray:
        """(n, 3) points of the family's structure, in A's frame, with depth > MIN_DEPTH in
        every camera and images inside every image. Rejection sampling from at most
        max_tries candidates (default 200 n + 2000); SceneSamplingError if short."""
        tries = 200 * n + 2000 if max_tries is None else int(max_tries)
        return self._rejection(self._draw_points, n, rng, tries, "points")

    def sample_segments(self, n: int, rng, max_tries: int | None = None) -> np.ndarray:
        """(n, 2, 3) segment endpoints: both visible in all views (as sample_points),
        image length >= MIN_SEGMENT_PX in every view, 3D line clear of every camera centre
        (distance >= MIN_LINE_CLEARANCE x the endpoints' distance). The first endpoint is
        a structure point; one on a plane keeps its segment on that plane. Length 0.1..0.5
        x the first endpoint's depth. max_tries default 500 n + 5000."""
        tries = 500 * n + 5000 if max_tries is None else int(max_tries)
        return self._rejection(self._draw_segments, n, rng, tries, "segments")


def _add_noise(px, rng, noise_px):
    if noise_px == 0:
        return px
    if noise_px < 0:
        raise ValueError(f"noise_px must be >= 0, got {noise_px}")
    if rng is None:
        raise ValueError("noise_px > 0 needs an rng (a numpy Generator)")
    return px + rng.normal(0.0, noise_px, px.shape)


# ----------------------------------------------------------------------------------
# Families
# ----------------------------------------------------------------------------------

_EX, _EY, _EZ = np.eye(3)


def _rot(axis, deg):
    return rotation_about_axis(axis, np.deg2rad(deg))


def _normal_form(Rs, cs):
    """World poses (R_v world-to-camera, centre c_v) -> R2, t2, R3, t3 relative to A."""
    RA, cA = Rs[0], cs[0]
    out = []
    for R, c in zip(Rs[1:], cs[1:]):
        out += [R @ RA.T, R @ (cA - c)]
    return out


def _planes_in_A(planes, RA, cA):
    """World planes n . X = d (rows [n, d]) -> the same planes in A's frame."""
    planes = np.asarray(planes, dtype=float)
    n, d = planes[:, :3], planes[:, 3]
    return np.column_stack([n @ RA.T, d - n @ cA])


def _object_rig(rng, spec):
    """Cameras on a sphere around p = (0, 0, rho); A's ideal pose is the world frame."""
    rho = rng.uniform(*spec["sphere_radius"])
    p = np.array([0.0, 0.0, rho])
    phi_b = rng.uniform(0, 2 * np.pi)
    # C departs from A in a direction 60..300 deg from B's, so B and C stay apart.
    phi_c = phi_b + np.deg2rad(rng.uniform(60, 300))
    Gs = [np.eye(3)] + [_rot([np.cos(phi), np.sin(phi), 0.0], rng.uniform(*spec["separation_deg"]))
                        for phi in (phi_b, phi_c)]
    Rs, cs = [], []
    for G in Gs:
        r = rho * (1 + rng.uniform(-spec["radius_jitter"], spec["radius_jitter"]))
        aim = _rot(rng.standard_normal(3), rng.uniform(0, spec["aim_jitter_deg"]))
        roll = _rot(_EZ, rng.uniform(-spec["roll_deg"], spec["roll_deg"]))
        # G moves A's pose about p: B's centre p - r G e_z, looking along G e_z at p.
        Rs.append(aim @ roll @ G.T)
        cs.append(p - r * G[:, 2])
    centre = Rs[0] @ (p - cs[0])
    radius = rho * rng.uniform(*spec["object_radius"])
    model = PointModel((centre[2] - radius, centre[2] + radius), centre=centre, radius=radius)
    return Rs, cs, model


def _normal3(rng, sd):
    # Clipped at 3 sd: the motion direction keeps within its family's promised cone.
    return float(np.clip(rng.normal(0.0, sd), -3 * sd, 3 * sd))


def _vehicle_rig(rng, spec, sideways):
    """Three frames of a moving camera: camera-to-world W = yaw @ pitch @ roll, each step
    taken in the camera's current frame, then the per-frame rotation changes."""
    psi = 0.0
    theta = rng.uniform(-spec["mount_pitch_deg"], spec["mount_pitch_deg"])
    phi = rng.uniform(-spec["mount_roll_deg"], spec["mount_roll_deg"])
    c = np.zeros(3)
    if sideways:
        side = rng.choice([-1.0, 1.0])
    else:
        yaw_rate = rng.uniform(-spec["yaw_rate_deg"], spec["yaw_rate_deg"])
    Rs, cs = [], []
    for _ in range(3):
        W = _rot(_EY, psi) @ _rot(_EX, theta) @ _rot(_EZ, phi)
        Rs.append(W.T)
        cs.append(c)
        step = rng.uniform(*spec["step"])
        if sideways:
            d = np.array([side, _normal3(rng, spec["vertical_sd"]),
                          _normal3(rng, spec["forward_sd"])])
            psi += rng.uniform(-spec["yaw_step_deg"], spec["yaw_step_deg"])
        else:
            d = np.array([_normal3(rng, spec["lateral_sd"]),
                          _normal3(rng, spec["vertical_sd"]), 1.0])
            psi += yaw_rate + rng.normal(0, spec["yaw_sd_deg"])
        c = c + step * W @ (d / np.linalg.norm(d))
        theta += rng.uniform(-spec["pitch_step_deg"], spec["pitch_step_deg"])
        phi += rng.uniform(-spec["roll_step_deg"], spec["roll_step_deg"])
    return Rs, cs


def _forward_rig(rng, spec):
    Rs, cs = _vehicle_rig(rng, spec, sideways=False)
    planes = [[*_EY, rng.uniform(*spec["height"])],            # ground, below (y down)
              [*(-_EX), rng.uniform(*spec["facade_offset"])],  # left facade
              [*_EX, rng.uniform(*spec["facade_offset"])],     # right facade
              [*_EZ, rng.uniform(*spec["far_wall"])]]          # end of the street
    model = PointModel(spec["depth"], planes=_planes_in_A(planes, Rs[0], cs[0]),
                       free_fraction=spec["free_fraction"])
    return Rs, cs, model


def _sideways_rig(rng, spec):
    Rs, cs = _vehicle_rig(rng, spec, sideways=True)
    tilt = rng.uniform(-spec["facade_tilt_deg"], spec["facade_tilt_deg"])
    planes = [[*_EY, rng.uniform(*spec["height"])],
              [*(_rot(_EY, tilt) @ _EZ), rng.uniform(*spec["facade_depth"])]]
    model = PointModel(spec["depth"], planes=_planes_in_A(planes, Rs[0], cs[0]),
                       free_fraction=spec["free_fraction"])
    return Rs, cs, model


_RIGS = {
    "object": lambda rng: _object_rig(rng, _OBJECT),
    "wide": lambda rng: _object_rig(rng, _WIDE),
    "forward": lambda rng: _forward_rig(rng, _FORWARD),
    "sideways": lambda rng: _sideways_rig(rng, _SIDEWAYS),
}


def _intrinsics(rng):
    w, h = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    f = rng.uniform(*FOCAL_RANGE)
    K = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
    return np.stack([K, K, K]), (w, h)


def _usable(scene, rng) -> bool:
    c = scene.centres
    ab, ac = c[1] - c[0], c[2] - c[0]
    sine = np.linalg.norm(np.cross(ab, ac)) / (np.linalg.norm(ab) * np.linalg.norm(ac))
    if sine < MIN_NONCOLLINEAR or not centres_independent(*scene.cams)[0]:
        return False
    return (len(scene._draw_points(_PROBE, rng)) >= _MIN_POINT_RATE * _PROBE
            and len(scene._draw_segments(_PROBE, rng)) >= _MIN_SEGMENT_RATE * _PROBE)


def sample_scene(family: str, rng) -> ThreeViewScene:
    """A random scene of `family` (ALL_FAMILIES), a deterministic function of the state
    of the numpy Generator rng. Redraws (bounded) scenes with nearly collinear centres or
    too few visible points/segments."""
    if family not in _RIGS:
        raise ValueError(f"unknown scene family {family!r}; expected one of {ALL_FAMILIES}")
    for _ in range(_SCENE_TRIES):
        K, size = _intrinsics(rng)
        Rs, cs, model = _RIGS[family](rng)
        R2, t2, R3, t3 = _normal_form(Rs, cs)
        scene = ThreeViewScene(family, R2, t2, R3, t3, K, size, model)
        if _usable(scene, rng):
            return scene
    raise SceneSamplingError(f"no usable {family} scene in {_SCENE_TRIES} draws")


def scenes(family: str, seed: int, count: int, start: int = 0) -> list[ThreeViewScene]:
    """Scenes start..start+count-1 of family with seed: scene i is
    sample_scene(family, scene_rng(seed, family, i)), the same wherever it is drawn."""
    return [sample_scene(family, scene_rng(seed, family, i)) for i in range(start, start + count)]


# ----------------------------------------------------------------------------------
# robust estimation instances (tests and bench/estimate.py)


@dataclass(frozen=True, eq=False)
class RobustInstance:
    """An estimation request drawn from a scene: `request` is the JSON body (points as
    pixel tracks, lines as segments), `outlier_points` / `outlier_lines` mark the
    tracks that were replaced by wrong matches, `scene` holds the truth."""

    scene: ThreeViewScene
    request: dict
    outlier_points: np.ndarray
    outlier_lines: np.ndarray
    noise_px: float
    outlier_fraction: float


def robust_instance(family: str, seed: int, index: int, n_points: int, n_lines: int,
                    noise_px: float = 1.0, outlier_fraction: float = 0.0,
                    options: dict | None = None) -> RobustInstance:
    """Scene `index` of `family` (scene_rng(seed, family, index, "robust")) with n_points
    point and n_lines segment tracks, N(0, noise_px²) pixel noise per coordinate, and
    round(outlier_fraction × count) tracks of each kind made wrong matches: a wrong
    match keeps its view A and takes the views B and C of another random 3D feature of
    the scene (what a matcher confusing similar features gives), so each of its views
    is a plausible image feature."""
    rng = scene_rng(seed, family, index, "robust")
    sc = sample_scene(family, rng)
    X = sc.sample_points(n_points, rng) if n_points else np.zeros((0, 3))
    S = sc.sample_segments(n_lines, rng) if n_lines else np.zeros((0, 2, 3))
    px = sc.project_points(X, rng, noise_px) if n_points else np.zeros((0, 3, 2))
    sg = sc.project_segments(S, rng, noise_px) if n_lines else np.zeros((0, 3, 2, 2))
    out_p = np.zeros(n_points, bool)
    out_l = np.zeros(n_lines, bool)
    k_p = int(round(outlier_fraction * n_points))
    k_l = int(round(outlier_fraction * n_lines))
    if k_p:
        out_p[rng.choice(n_points, k_p, replace=False)] = True
        Xw = sc.sample_points(k_p, rng)
        px[out_p, 1:] = sc.project_points(Xw, rng, noise_px)[:, 1:]
    if k_l:
        out_l[rng.choice(n_lines, k_l, replace=False)] = True
        Sw = sc.sample_segments(k_l, rng)
        sg[out_l, 1:] = sc.project_segments(Sw, rng, noise_px)[:, 1:]
    request = {"points": px.tolist(), "lines": sg.reshape(n_lines, 3, 4).tolist(),
               "intrinsics": sc.K.tolist(), "options": dict(options or {})}
    return RobustInstance(sc, request, out_p, out_l, float(noise_px), float(outlier_fraction))


def pose_errors_deg(cams, scene: ThreeViewScene) -> dict:
    """Rotation and translation-direction errors (degrees) of estimated cameras
    (3, 3, 4), A = [I|0], against the scene's: for B and C, and the largest of them."""
    out = {}
    for name, v in (("B", 1), ("C", 2)):
        R, t = cams[v][:, :3], cams[v][:, 3]
        Rt, tt = scene.rotations[v], scene.translations[v]
        c = np.clip((np.trace(R.T @ Rt) - 1) / 2, -1.0, 1.0)
        out[f"rotation_{name}"] = float(np.degrees(np.arccos(c)))
        ct = np.clip(t @ tt / (np.linalg.norm(t) * np.linalg.norm(tt)), -1.0, 1.0)
        out[f"translation_{name}"] = float(np.degrees(np.arccos(ct)))
    out["max"] = max(out.values())
    return out
