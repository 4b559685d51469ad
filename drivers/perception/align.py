"""Depth aligned to the colour image only where it is read: :class:`PatchAlignedDepth`.

The tracker reads depth in about a dozen small patches per frame (the torso landmarks, the
shoulder midpoint and the midline between shoulders and hips, ``drivers.perception.centroid``),
yet ``rs.align`` maps every pixel of the depth image into the colour image: ~4 ms of CPU per
640x480 frame here, against well under 1 ms for the patches. :class:`PatchAlignedDepth`
behaves like the aligned depth image in metres (``shape`` is the colour image's, and slicing
``depth[v0:v1, u0:u1]`` returns that block as ``rs.align`` would fill it) but only aligns the
block asked for:

1. the depth pixels that can land in the block are those between the block's corners
   projected into the depth image at ``min_depth_m`` and at ``max_depth_m`` (the epipolar
   band; with the D435i's 15 mm baseline a few tens of pixels wide at most);
2. each of them is deprojected at its own depth (depth intrinsics), moved into the colour
   camera (the depth-to-colour extrinsics) and projected (colour intrinsics), like
   librealsense's ``align_z_to_other``: the pixel's two corners (u -/+ 0.5, v -/+ 0.5) give
   the colour pixels it covers, and they get its depth value (librealsense stores the depth
   camera's z there, and so does this);
3. where two depth pixels cover one colour pixel the nearer wins (librealsense keeps the last
   one written; the two differ only on occlusion edges, by the choice between two
   neighbouring surfaces).

Only the pinhole model is implemented: when either stream has non-zero distortion
coefficients (not the case for a D435i's depth and colour streams at the usual resolutions)
the camera falls back to ``rs.align`` on the whole frame (``drivers.realsense.pipeline``).
"""

from __future__ import annotations

import numpy as np

from drivers.perception.extrinsics import CameraIntrinsics


def _pinhole(intr: CameraIntrinsics) -> bool:
    return intr.model == "none" or not any(intr.coeffs)


def patch_alignment_possible(depth: CameraIntrinsics, color: CameraIntrinsics) -> bool:
    """Whether :class:`PatchAlignedDepth` models these streams exactly (no distortion)."""
    return _pinhole(depth) and _pinhole(color)


class PatchAlignedDepth:
    """The depth image aligned to colour, in metres, computed per slice (module docstring).

    ``R``/``t``: depth camera -> colour camera (``p_colour = R @ p_depth + t``, metres)."""

    def __init__(self, depth_raw: np.ndarray, depth_scale_m: float,
                 depth_intr: CameraIntrinsics, color_intr: CameraIntrinsics,
                 R: np.ndarray, t: np.ndarray, min_depth_m: float = 0.2,
                 max_depth_m: float = 8.0) -> None:
        self.raw = depth_raw
        self.scale = float(depth_scale_m)
        self.di, self.ci = depth_intr, color_intr
        self.R = np.asarray(R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(t, dtype=np.float64).reshape(3)
        self.Rinv = self.R.T
        self.min_z, self.max_z = float(min_depth_m), float(max_depth_m)
        self.shape = (int(color_intr.height), int(color_intr.width))
        self.pixels_aligned = 0  # depth pixels mapped so far (for the benchmark)

    # the pieces of an ndarray's interface that the depth sampling uses
    @property
    def ndim(self) -> int:
        return 2

    def __getitem__(self, key) -> np.ndarray:
        if not (isinstance(key, tuple) and len(key) == 2
                and all(isinstance(k, slice) and k.step in (None, 1) for k in key)):
            raise TypeError("PatchAlignedDepth supports [v0:v1, u0:u1] slices only")
        H, W = self.shape
        v0, v1, _ = key[0].indices(H)
        u0, u1, _ = key[1].indices(W)
        return self.block(u0, u1, v0, v1)

    def full(self) -> np.ndarray:
        """The whole aligned image (what ``rs.align`` makes; for tests and tools)."""
        return self.block(0, self.shape[1], 0, self.shape[0])

    def _roi(self, u0: int, u1: int, v0: int, v1: int) -> tuple[int, int, int, int]:
        """Depth-image rows/columns whose pixels can land in colour block [v0:v1, u0:u1]:
        the block's corners projected at the nearest and the farthest depth (plain floats:
        numpy's per-call cost would dominate for 8 points)."""
        ci, di = self.ci, self.di
        R, t = self.Rinv, self.t
        xs, ys = [], []
        for u in (u0 - 0.5, u1 - 0.5):
            for v in (v0 - 0.5, v1 - 0.5):
                x, y = (u - ci.ppx) / ci.fx, (v - ci.ppy) / ci.fy
                for z in (self.min_z, self.max_z):
                    px, py, pz = x * z - t[0], y * z - t[1], z - t[2]
                    qx = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz
                    qy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz
                    qz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz
                    xs.append(qx / qz * di.fx + di.ppx)
                    ys.append(qy / qz * di.fy + di.ppy)
        Hd, Wd = self.raw.shape
        return (max(0, int(np.floor(min(xs))) - 1), min(Wd, int(np.ceil(max(xs))) + 2),
                max(0, int(np.floor(min(ys))) - 1), min(Hd, int(np.ceil(max(ys))) + 2))

    def block(self, u0: int, u1: int, v0: int, v1: int) -> np.ndarray:
        """Aligned depth (float32 metres, 0 = none) of colour pixels [v0:v1, u0:u1]."""
        out = np.zeros((max(0, v1 - v0), max(0, u1 - u0)), np.float32)
        if out.size == 0:
            return out
        # 1. the depth pixels that can land in the block
        x0, x1, y0, y1 = self._roi(u0, u1, v0, v1)
        if x0 >= x1 or y0 >= y1:
            return out
        roi = self.raw[y0:y1, x0:x1]
        yy, xx = np.nonzero(roi)
        if yy.size == 0:
            return out
        z = roi[yy, xx] * self.scale  # float64
        self.pixels_aligned += int(z.size)
        # 2. both corners of each depth pixel into the colour image
        di, ci, R, t = self.di, self.ci, self.R, self.t
        xn = (xx + (x0 - di.ppx)) / di.fx
        yn = (yy + (y0 - di.ppy)) / di.fy
        hx, hy = 0.5 / di.fx, 0.5 / di.fy
        corners = []
        for ox, oy in ((-hx, -hy), (hx, hy)):
            px, py = (xn + ox) * z, (yn + oy) * z
            X = R[0, 0] * px + R[0, 1] * py + R[0, 2] * z + t[0]
            Y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * z + t[1]
            Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * z + t[2]
            corners.append((np.rint(X / Z * ci.fx + ci.ppx).astype(np.int64),
                            np.rint(Y / Z * ci.fy + ci.ppy).astype(np.int64)))
        (a0, b0), (a1, b1) = corners
        ulo, uhi = np.minimum(a0, a1), np.maximum(a0, a1)
        vlo, vhi = np.minimum(b0, b1), np.maximum(b0, b1)
        keep = (uhi >= u0) & (ulo < u1) & (vhi >= v0) & (vlo < v1)
        if not keep.any():
            return out
        ulo, uhi, vlo, vhi = ulo[keep] - u0, uhi[keep] - u0, vlo[keep] - v0, vhi[keep] - v0
        zf = z[keep].astype(np.float32)
        # 3. splat each pixel's footprint (a pixel covers 1-3 colour pixels a side); the
        # nearest wins
        h, w = out.shape
        flat = np.full(out.size, np.inf, np.float32)
        for dv_ in range(int((vhi - vlo).max()) + 1):
            vv = vlo + dv_
            okv = (vv <= vhi) & (vv >= 0) & (vv < h)
            for du_ in range(int((uhi - ulo).max()) + 1):
                uu = ulo + du_
                ok = okv & (uu <= uhi) & (uu >= 0) & (uu < w)
                np.minimum.at(flat, vv[ok] * w + uu[ok], zf[ok])
        best = flat.reshape(out.shape)
        hit = np.isfinite(best)
        out[hit] = best[hit]
        return out
