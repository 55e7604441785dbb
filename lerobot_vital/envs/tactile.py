"""A GelSight-like tactile image rendered from contact geometry and the measured pad force.

The gel is modelled as an elastic layer pressed by each touching object: the indentation depth is the
substep-averaged normal pad force divided by the gel stiffness, and the height map is
`clip(indentation - gap, 0)`, where `gap` is the distance from each gel point to the touching object's
surface (analytic signed distances of MuJoCo primitives). So the imprint has the object's contact shape
(box face, box edge, cylinder line, peg rim) and grows in depth and area with force. It is shaded by three
coloured lights from different azimuths (as GelSight's R/G/B LEDs) from the height map's normals, tinted by
depth, and overlaid with a marker grid whose dots shift with the tangential (shear) force inside the contact.

Image layout: rows run from the fingertip's top (+z of the finger) to its bottom, columns along the
finger's +x (away from the robot at zero yaw), seen from inside the sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# MuJoCo geom type ids (mjtGeom) handled by the signed distance functions below.
GEOM_SPHERE, GEOM_CAPSULE, GEOM_ELLIPSOID, GEOM_CYLINDER, GEOM_BOX = 2, 3, 4, 5, 6


@dataclass(frozen=True)
class GelSightConfig:
    """Optical and mechanical constants of the simulated sensor.

    Attributes:
        pad_half_u / pad_half_v: half extents (m) of the sensing area along image columns / rows.
        grid: resolution of the height map computed from geometry, upsampled to the image size.
        stiffness: gel stiffness (N/m); indentation = normal force / stiffness.
        max_depth: indentation (m) that maps to full shading contrast.
        shear_gain: marker displacement (m) per newton of shear inside the contact.
        markers_per_side: marker grid size.
        marker_radius: marker dot radius as a fraction of the marker spacing.
    """

    pad_half_u: float = 0.012
    pad_half_v: float = 0.012
    grid: int = 32
    stiffness: float = 5000.0
    max_depth: float = 0.004
    shear_gain: float = 0.00035
    markers_per_side: int = 7
    marker_radius: float = 0.16


def _box_sdf(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    d = np.abs(q) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return outside + inside


def _cylinder_sdf(q: np.ndarray, radius: float, half_length: float) -> np.ndarray:
    d = np.stack([np.hypot(q[:, 0], q[:, 1]) - radius, np.abs(q[:, 2]) - half_length], axis=-1)
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)


def _capsule_sdf(q: np.ndarray, radius: float, half_length: float) -> np.ndarray:
    z = np.clip(q[:, 2], -half_length, half_length)
    return np.linalg.norm(q - np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=-1), axis=-1) - radius


def geom_sdf(
    points: np.ndarray, geom_type: int, size: np.ndarray, pos: np.ndarray, mat: np.ndarray
) -> np.ndarray:
    """Signed distance (m) from world `points` (N, 3) to a MuJoCo primitive with world pose (pos, mat)."""
    q = (points - pos) @ mat.reshape(3, 3)  # (N, 3) in the geom frame
    if geom_type == GEOM_BOX:
        return _box_sdf(q, size[:3])
    if geom_type == GEOM_CYLINDER:
        return _cylinder_sdf(q, size[0], size[1])
    if geom_type == GEOM_CAPSULE:
        return _capsule_sdf(q, size[0], size[1])
    if geom_type == GEOM_SPHERE:
        return np.linalg.norm(q, axis=-1) - size[0]
    if geom_type == GEOM_ELLIPSOID:  # first-order approximation, exact on the axes
        k0 = np.linalg.norm(q / size[:3], axis=-1)
        k1 = np.linalg.norm(q / size[:3] ** 2, axis=-1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)
    raise ValueError(f"geom_type {geom_type} has no signed distance function")


def _interp_matrix(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) bilinear interpolation weights between cell-centred grids."""
    x = (np.arange(n_out) + 0.5) * n_in / n_out - 0.5
    x0 = np.clip(np.floor(x).astype(int), 0, n_in - 1)
    x1 = np.clip(x0 + 1, 0, n_in - 1)
    w1 = np.clip(x - x0, 0.0, 1.0)
    a = np.zeros((n_out, n_in), np.float32)
    a[np.arange(n_out), x0] += 1.0 - w1
    a[np.arange(n_out), x1] += w1
    return a


_BLUR_TAPS = np.array([1.0, 2.0, 3.0, 2.0, 1.0], np.float32) / 9.0


def _edge_index(n: int) -> np.ndarray:
    """Indices of a length-n axis padded by 2 with its edge values (what `np.pad(mode="edge")` does)."""
    return np.clip(np.arange(-2, n + 2), 0, n - 1)


def _blur(h: np.ndarray) -> np.ndarray:
    """Separable [1 2 3 2 1]/9 blur with edge padding: the gel spreads an indentation over ~1.5 mm.

    The taps are accumulated in order (rows, then columns) into one buffer, as a sum of shifted copies.
    """
    k = _BLUR_TAPS
    n, m = h.shape
    p = h[_edge_index(n)]  # (n + 4, m)
    rows = k[0] * p[0:n]
    for i in range(1, 5):
        rows += k[i] * p[i : i + n]
    p = rows[:, _edge_index(m)]  # (n, m + 4)
    out = k[0] * p[:, 0:m]
    for i in range(1, 5):
        out += k[i] * p[:, i : i + m]
    return out


class GelSightRenderer:
    """Renders (S, S, 3) uint8 GelSight-like images from a gap map, a normal force and a shear force."""

    def __init__(self, image_size: int, config: GelSightConfig | None = None):
        self.config = config or GelSightConfig()
        self.image_size = image_size
        cfg, s = self.config, image_size
        g = cfg.grid
        # Gel sample points in the pad frame: u along columns, v along rows (top row is +v).
        u = (np.arange(g) + 0.5) / g * 2 * cfg.pad_half_u - cfg.pad_half_u
        v = cfg.pad_half_v - (np.arange(g) + 0.5) / g * 2 * cfg.pad_half_v
        vv, uu = np.meshgrid(v, u, indexing="ij")
        self.grid_uv = np.stack([uu.ravel(), vv.ravel()], axis=-1)  # (G*G, 2)
        self._grid_local = np.zeros((g * g, 3))  # gel points in the face frame (u -> x, v -> z)
        self._grid_local[:, 0], self._grid_local[:, 2] = self.grid_uv[:, 0], self.grid_uv[:, 1]
        self._up = _interp_matrix(s, g)  # (S, G)
        # Pixel coordinates in marker-spacing units for the marker pattern.
        pix = (np.arange(s, dtype=np.float32) + 0.5) / s
        self._pu, self._pv = (
            g.astype(np.float32) for g in np.meshgrid(pix * cfg.markers_per_side, pix * cfg.markers_per_side)
        )
        # Three lights at 120 degree azimuths, 45 degree elevation, coloured red, green and blue.
        az = np.deg2rad([90.0, 210.0, 330.0])
        self._lights = (np.stack([np.cos(az), np.sin(az), np.ones(3)], axis=-1) / np.sqrt(2.0)).astype(
            np.float32
        )
        self._base_rgb = np.array([118.0, 128.0, 150.0], np.float32)
        self._depth_tint = np.array([55.0, 35.0, -30.0], np.float32)
        # The gel is bonded to the sensor frame: shear displacement fades towards the pad border.
        window = np.sin(np.pi * pix) ** 0.5
        self._shear_window = np.outer(window, window).astype(np.float32)  # (S, S)
        self._idle = self._compose(np.zeros((s, s), np.float32), np.zeros(2, np.float32))

    def gap_map(
        self,
        pad_pos: np.ndarray,
        pad_mat: np.ndarray,
        geoms: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]],
    ) -> np.ndarray:
        """(G, G) distance (m) from the gel surface to the nearest touching geom.

        `pad_pos`/`pad_mat` give the gel face frame (face normal = its +y axis); `geoms` is a list of
        (mjtGeom type, size, world pos, world 3x3 matrix flattened).
        """
        g = self.config.grid
        rot = pad_mat.reshape(3, 3)
        points = pad_pos + self._grid_local @ rot.T  # (G*G, 3)
        gap = np.full(g * g, np.inf)
        for geom_type, size, pos, mat in geoms:
            gap = np.minimum(gap, geom_sdf(points, geom_type, size, pos, mat))
        return gap.reshape(g, g)

    def height_map(self, gap: np.ndarray, normal_force: float) -> np.ndarray:
        """(G, G) gel indentation (m): clip(force / stiffness - gap, 0), spread by the gel."""
        indentation = max(float(normal_force), 0.0) / self.config.stiffness
        return _blur(np.clip(indentation - np.maximum(gap, 0.0), 0.0, None).astype(np.float32))

    def render(
        self, gap: np.ndarray | None, normal_force: float, shear: np.ndarray | None = None
    ) -> np.ndarray:
        """(S, S, 3) uint8 tactile image. `gap` (G, G) m or None (no contact); `shear` (2,) N in (u, v)."""
        if gap is None or normal_force <= 0.0:
            return self._idle.copy()
        h = self.height_map(gap, normal_force)
        if not h.any():
            return self._idle.copy()
        h_img = self._up @ h @ self._up.T  # (S, S)
        shear = np.zeros(2, np.float32) if shear is None else np.asarray(shear, np.float32)
        return self._compose(h_img, shear)

    def _compose(self, h: np.ndarray, shear: np.ndarray) -> np.ndarray:
        cfg, s = self.config, self.image_size
        h = h.astype(np.float32, copy=False)
        # Surface slopes (exaggerated so sub-mm imprints read clearly); +v is up in the image.
        scale = np.float32(2.5 / (2 * cfg.pad_half_u / s) / 2.0)
        gx = np.zeros_like(h)
        gy = np.zeros_like(h)
        gx[:, 1:-1] = (h[:, 2:] - h[:, :-2]) * scale
        gy[1:-1] = (h[:-2] - h[2:]) * scale  # rows go down, v goes up
        inv_norm = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
        depth = np.clip(h * np.float32(1.0 / cfg.max_depth), 0.0, 1.0)
        # Markers displaced by shear where the gel is in contact (weight ~ local indentation).
        weight = np.clip(h * np.float32(4.0 / cfg.max_depth), 0.0, 1.0) * self._shear_window
        disp = shear * cfg.shear_gain / (2 * cfg.pad_half_u) * cfg.markers_per_side  # marker units
        mu = self._pu - np.float32(disp[0]) * weight
        mv = self._pv + np.float32(disp[1]) * weight
        mu -= np.floor(mu) + 0.5
        mv -= np.floor(mv) + 0.5
        dots = np.clip(
            (np.sqrt(mu * mu + mv * mv) - cfg.marker_radius) * (s / cfg.markers_per_side), 0.0, 1.0
        )
        dots = 0.25 + 0.75 * dots
        rgb = np.empty((s, s, 3), np.float32)
        for c in range(3):  # Lambertian term of light c minus its flat-gel value, plus depth tint
            lx, ly, lz = self._lights[c]
            shade = (-gx * lx + gy * ly + lz) * inv_norm - lz
            rgb[..., c] = (self._base_rgb[c] + 130.0 * shade + self._depth_tint[c] * depth) * dots
        return np.clip(rgb, 0, 255).astype(np.uint8)
