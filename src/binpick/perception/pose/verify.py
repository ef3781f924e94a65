"""Verification: a pose hypothesis against the frame's measured depth (free space).

**Verification** renders a candidate into the frame (ray casting) and compares it with the
measured depth pixel by pixel: the fraction of the model's pixels where the sensor saw a surface
more than ``free_space_margin`` behind the model (it saw through it; a tall part turned onto its
neighbouring face, or a bracket turned over, overhangs the measured outline), letting the model's
image slide by ``verify_slack_px`` pixels so that a 1-3 mm offset, which the refinement removes,
does not decide between rotations (:meth:`Verification.visible_surface_violation`).
:class:`FreeSpace` holds one frame's depth and the cheap batched free-space term of the general
path's pre-scores (:meth:`FreeSpace.violations`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from binpick.perception.pose.model import PoseModel
from binpick.types import FloatArray

RENDER_PAD = 12  # the verification's image shifts reach at most this far, px


@dataclass(frozen=True)
class FreeSpace:
    """The measured depth of one frame, for the free-space test of pose hypotheses.

    depth: ``(H, W)`` metres (0 = no measurement); K: ``(3, 3)``; T_world_cam: ``(4, 4)``;
    floor_z: height of the bin floor (world z, m), or None: a part cannot reach below it.
    """

    depth: NDArray[np.float32]
    K: FloatArray
    T_world_cam: FloatArray
    floor_z: float | None = None

    @cached_property
    def nearest_depth(self) -> NDArray[np.float32]:
        """``(H, W)`` smallest depth within 2 pixels (0 where any of them has no measurement): a
        model point near a silhouette is not in free space because of a pixel's misalignment."""
        from scipy import ndimage

        return np.asarray(ndimage.minimum_filter(self.depth, size=5, mode="nearest"), np.float32)

    @cached_property
    def pixel_rays(self) -> FloatArray:
        """``(H, W, 3)`` camera-frame ray of each pixel, scaled to camera z = 1."""
        h, w = self.depth.shape
        vv, uu = np.mgrid[0:h, 0:w]
        return np.stack([(uu - self.K[0, 2]) / self.K[0, 0], (vv - self.K[1, 2]) / self.K[1, 1],
                         np.ones((h, w))], -1)

    @cached_property
    def padded_depth(self) -> NDArray[np.float64]:
        """The depth with ``RENDER_PAD`` pixels of no measurement (0) around it."""
        return np.pad(np.asarray(self.depth, np.float64), RENDER_PAD)

    def violations(self, points: NDArray[np.floating], mask: NDArray[np.bool_], margin: float) -> FloatArray:
        """``(H,)`` for each set of world points ``points[h][mask[h]]`` (``points (H, n, 3)``), the
        fraction of those with a measurement (:attr:`nearest_depth`) that lie more than ``margin`` (m)
        in front of it (in space the sensor saw through); 0 when none has a measurement (1 for an
        empty set). The cheap free-space term of the general path's pre-scores."""
        T = self.T_world_cam
        q = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]
        return self.violations_cam(q, mask, margin)

    def violations_cam(self, q: NDArray[np.floating], mask: NDArray[np.bool_], margin: float) -> FloatArray:
        """:meth:`violations` of points given in the camera frame, ``q (H, n, 3)``."""
        depth = self.nearest_depth
        h, w = depth.shape
        z = q[..., 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = 1.0 / z
            u = np.rint(self.K[0, 0] * q[..., 0] * inv + self.K[0, 2])
            v = np.rint(self.K[1, 1] * q[..., 1] * inv + self.K[1, 2])
        # behind the camera, off the image (NaN and inf compare False) or not asked: no measurement
        inside = (z > 1e-6) & mask & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(z.shape)
        d[inside] = depth[v[inside].astype(np.intp), u[inside].astype(np.intp)]
        meas = d > 0
        bad = (z < d - margin) & meas
        cnt = meas.sum(1)
        return np.where(cnt > 0, bad.sum(1) / np.maximum(cnt, 1), np.where(mask.any(1), 0.0, 1.0))


class Verification(PoseModel):
    """The visible-surface test of poses of the part (:class:`PoseModel`) against a frame."""

    def visible_surface_violation(self, T: NDArray[np.floating], view: FreeSpace | None,
                                  slack_px: int = 0) -> float:
        """The visible-surface test of a pose: the fraction of the pixels the posed model covers (it
        ray-cast into the frame, see :meth:`render_check`) where the sensor measured a surface more
        than ``free_space_margin`` behind the model's (it saw through the model), among those where
        it measured the model's surface or behind it, plus the fraction of the model's points more
        than that below the floor; 0 without a ``view``. A measured surface in front of the model
        (occlusion) and pixels without a measurement are no evidence either way. With ``slack_px``
        the model's image may move by up to that many pixels in each image direction and the least
        fraction counts: a pose that a refinement can still slide into place is not penalised for
        the band along its outline that a 1-3 mm offset shows. A tall part turned onto its
        neighbouring face, or a bracket turned over, overhangs the measured outline by more: the
        sensor saw the floor or a neighbour where the model would be."""
        if view is None:
            return 0.0
        margin = self.pcfg.free_space_margin
        below = 0.0
        if view.floor_z is not None:
            z = self.model_points @ T[2, :3] + T[2, 3]
            below = float(np.mean(z < view.floor_z - margin))
        counts = self.render_check(T, view, slack_px)
        fractions = [th / (mt + th) for mt, th, _oc in counts if mt + th > 0]
        return (min(fractions) if fractions else 1.0) + below

    def render_check(self, T: NDArray[np.floating], view: FreeSpace, slack_px: int = 0,
                     max_rays: int = 6000) -> list[tuple[int, int, int]]:
        """The posed model ray-cast into the frame and compared with the measured depth, pixel by
        pixel (every pixel of the model's image bounding box, or every ``step``-th in both directions
        so that at most ``max_rays`` are cast): counts ``(matched, seen through, occluded)`` of the
        pixels where the measurement lies within ``free_space_margin`` of the model's surface, behind
        it by more (the sensor saw through the model: it cannot be there) and in front of it by more.
        Pixels without a measurement (or off the image) are not counted. One triple per image shift
        of the model by ``(du, dv)`` steps, ``|du|, |dv| <= slack_px`` (at most ``RENDER_PAD``
        pixels; the unshifted one first); ``[(0, 0, 0)]`` for a model at or behind the camera."""
        Tc = view.T_world_cam
        K = view.K
        h, w = view.depth.shape
        lo, hi = self.part.mesh.bounds
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        q = (corners @ T[:3, :3].T + T[:3, 3] - Tc[:3, 3]) @ Tc[:3, :3]
        if np.any(q[:, 2] <= 1e-3):
            return [(0, 0, 0)]
        u = K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2]
        v = K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]
        step = max(1, int(np.ceil(np.sqrt((u.max() - u.min() + 1) * (v.max() - v.min() + 1) / max_rays))))
        k = min(int(slack_px), RENDER_PAD // step)
        # the model's image bounding box, clipped to the image (the rays), and the measured depth
        # around it with k steps to spare (from the zero-padded depth: no measurement off the image)
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, w)
        v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, h)
        if u1 <= u0 or v1 <= v0:
            return [(0, 0, 0)] * (2 * k + 1) ** 2
        d_cam = view.pixel_rays[v0:v1:step, u0:u1:step].reshape(-1, 3)
        R_oc = T[:3, :3].T @ Tc[:3, :3]
        origin = T[:3, :3].T @ (Tc[:3, 3] - T[:3, 3])
        dirs = d_cam @ R_oc.T
        rays = np.hstack([np.broadcast_to(origin, dirs.shape), dirs]).astype(np.float32)
        # directions with camera z = 1, so t_hit = depth
        z = self.scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy()  # type: ignore[call-overload]
        hit = np.isfinite(z)
        gv, gu = np.divmod(np.flatnonzero(hit), len(range(u0, u1, step)))
        rows = v0 + step * gv + RENDER_PAD
        cols = u0 + step * gu + RENDER_PAD
        zm = z[hit]
        m = self.pcfg.free_space_margin
        shifts = np.array([(0, 0)] + [(du, dv) for dv in range(-k, k + 1) for du in range(-k, k + 1)
                                      if (du, dv) != (0, 0)])
        # the model's depth image moved by (du, dv) grid steps, compared with the measurement there
        ms = view.padded_depth[rows[None] + step * shifts[:, 1, None], cols[None] + step * shifts[:, 0, None]]
        dz = ms - zm[None]
        known = ms > 0
        through = np.count_nonzero(known & (dz > m), axis=1)
        occluded = np.count_nonzero(known & (dz < -m), axis=1)
        matched = np.count_nonzero(known, axis=1) - through - occluded
        return [(int(a), int(b), int(o)) for a, b, o in zip(matched, through, occluded, strict=True)]
