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

from collections.abc import Sequence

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
        self._cache: dict[tuple[int, int, int, int], np.ndarray] = {}  # prefetch()ed blocks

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
        got = self._cache.get((u0, u1, v0, v1))
        if got is not None:
            return got
        return self.block(u0, u1, v0, v1)

    def full(self) -> np.ndarray:
        """The whole aligned image (what ``rs.align`` makes; for tests and tools)."""
        return self.block(0, self.shape[1], 0, self.shape[0])

    def prefetch(self, boxes: Sequence[tuple[int, int, int, int]]) -> None:
        """Align the colour blocks ``(u0, u1, v0, v1)`` (already clipped to the image) in one
        pass and keep them: a later slice ``[v0:v1, u0:u1]`` of one of them costs nothing.
        The tracker reads about a dozen patches per frame; numpy's cost per call, not the
        pixels, is what one pass per patch spends."""
        todo = [b for b in dict.fromkeys(tuple(int(x) for x in b) for b in boxes)
                if b not in self._cache]
        if todo:
            self._cache.update(zip(todo, self.blocks(todo), strict=True))

    def block(self, u0: int, u1: int, v0: int, v1: int) -> np.ndarray:
        """Aligned depth (float32 metres, 0 = none) of colour pixels [v0:v1, u0:u1]."""
        return self.blocks([(u0, u1, v0, v1)])[0]

    def _rois(self, b: np.ndarray) -> np.ndarray:
        """Per block (rows of ``b``: u0, u1, v0, v1), the depth-image columns/rows x0, x1,
        y0, y1 whose pixels can land in it: the block's corners projected at the nearest and
        the farthest depth (the epipolar band)."""
        ci, di = self.ci, self.di
        us = np.stack([b[:, 0], b[:, 1]], 1) - 0.5  # (B, 2)
        vs = np.stack([b[:, 2], b[:, 3]], 1) - 0.5
        x = ((us - ci.ppx) / ci.fx)[:, :, None, None]  # (B, 2, 1, 1)
        y = ((vs - ci.ppy) / ci.fy)[:, None, :, None]  # (B, 1, 2, 1)
        z = np.array([self.min_z, self.max_z])[None, None, None, :]
        t = self.t
        px, py, pz = x * z - t[0], y * z - t[1], np.broadcast_to(z - t[2], (1, 1, 1, 2))
        R = self.Rinv
        q = [R[i, 0] * px + R[i, 1] * py + R[i, 2] * pz for i in range(3)]
        xs = (q[0] / q[2] * di.fx + di.ppx).reshape(len(b), -1)
        ys = (q[1] / q[2] * di.fy + di.ppy).reshape(len(b), -1)
        Hd, Wd = self.raw.shape
        return np.stack([np.maximum(0, np.floor(xs.min(1)).astype(np.int64) - 1),
                         np.minimum(Wd, np.ceil(xs.max(1)).astype(np.int64) + 2),
                         np.maximum(0, np.floor(ys.min(1)).astype(np.int64) - 1),
                         np.minimum(Hd, np.ceil(ys.max(1)).astype(np.int64) + 2)], 1)

    def blocks(self, boxes: Sequence[tuple[int, int, int, int]]) -> list[np.ndarray]:
        """Aligned depth (float32 metres, 0 = none) of each colour block ``(u0, u1, v0,
        v1)``, all in one vectorized pass (blocks may overlap: each is aligned on its own)."""
        b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
        w = np.maximum(0, b[:, 1] - b[:, 0])
        h = np.maximum(0, b[:, 3] - b[:, 2])
        off = np.concatenate([[0], np.cumsum(w * h)])
        flat = np.full(int(off[-1]), np.inf, np.float32)
        outs = [flat[off[i]:off[i + 1]].reshape(h[i], w[i]) for i in range(len(b))]
        # 1. the depth pixels that can land in each block
        xs, ys, zs, ids = [], [], [], []
        live = np.flatnonzero(w * h > 0)
        if live.size:
            rois = self._rois(b[live]).tolist()
            for i, (x0, x1, y0, y1) in zip(live.tolist(), rois, strict=True):
                if x0 >= x1 or y0 >= y1:
                    continue
                roi = self.raw[y0:y1, x0:x1]
                yy, xx = np.nonzero(roi)
                if yy.size:
                    xs.append(xx + x0)
                    ys.append(yy + y0)
                    zs.append(roi[yy, xx])
                    ids.append(np.full(yy.size, i, np.int64))
        if zs:
            self._splat(flat, np.concatenate(xs), np.concatenate(ys),
                        np.concatenate(zs) * self.scale, np.concatenate(ids), b, w, h, off)
        for out in outs:
            out[np.isinf(out)] = 0.0
        return outs

    def _splat(self, flat: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray,
               ids: np.ndarray, b: np.ndarray, w: np.ndarray, h: np.ndarray,
               off: np.ndarray) -> None:
        """2.-3. of the module docstring for depth pixels (x, y) of depth z (float64
        metres), each into its block ``ids``: the nearest wins."""
        self.pixels_aligned += int(z.size)
        # 2. both corners of each depth pixel into the colour image
        di, ci, R, t = self.di, self.ci, self.R, self.t
        xn = (x - di.ppx) / di.fx
        yn = (y - di.ppy) / di.fy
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
        u0, v0, wb, hb = b[ids, 0], b[ids, 2], w[ids], h[ids]
        ulo, uhi = np.minimum(a0, a1) - u0, np.maximum(a0, a1) - u0
        vlo, vhi = np.minimum(b0, b1) - v0, np.maximum(b0, b1) - v0
        keep = (uhi >= 0) & (ulo < wb) & (vhi >= 0) & (vlo < hb)
        if not keep.any():
            return
        ulo, uhi, vlo, vhi = ulo[keep], uhi[keep], vlo[keep], vhi[keep]
        wb, hb, base = wb[keep], hb[keep], off[:-1][ids[keep]]
        zf = z[keep].astype(np.float32)
        # 3. splat each pixel's footprint (a pixel covers 1-3 colour pixels a side); the
        # nearest wins
        for dv_ in range(int((vhi - vlo).max()) + 1):
            vv = vlo + dv_
            okv = (vv <= vhi) & (vv >= 0) & (vv < hb)
            for du_ in range(int((uhi - ulo).max()) + 1):
                uu = ulo + du_
                ok = okv & (uu <= uhi) & (uu >= 0) & (uu < wb)
                np.minimum.at(flat, base[ok] + vv[ok] * wb[ok] + uu[ok], zf[ok])
