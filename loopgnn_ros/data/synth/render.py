"""Perspective-correct z-buffered renderer of a synthetic world (numpy + OpenCV).

Each visible facade segment is clipped against the near plane, its texture (at the mip level that fits
its distance) is warped into its image bounding box by the texture-to-image homography, and the
per-pixel inverse depth (affine in the pixel coordinates for a plane) is tested against an inverse-depth
buffer. The ground is looked up per pixel: the ray hits the plane ``z = 0``, the hit point selects a
hashed, rotated tile of a grass and a dirt atlas, blended by the world's track map. Above the horizon a
sky gradient.
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import invert
from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.data.synth.ground import apply_ground_patches
from loopgnn_ros.data.synth.textures import (
    GROUND_TEXEL_M,
    compose_ground,
    get_family,
    make_texture,
    texture_size_px,
)
from loopgnn_ros.data.synth.world import Face, GroundMap, World

__all__ = ["RenderConfig", "Renderer"]

LOG = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]
TexKey = tuple[str, int, float, float, float]


@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings.

    Attributes:
        near, far: clip distances in metres (facades beyond ``far`` are culled).
        segment_m: facades are split into segments at most this wide (tighter boxes, better mip levels).
        ground_far: ground farther than this fades into the horizon colour.
    """

    near: float = 0.3
    far: float = 140.0
    segment_m: float = 5.0
    ground_far: float = 160.0


@dataclass
class _Quads:
    """Facade segments as arrays: texture frame (P0, U, V) of the whole face and the segment corners."""

    p0: F64  # [Q x 3]
    u: F64  # [Q x 3] TR - TL of the face
    v: F64  # [Q x 3] BL - TL of the face
    corners: F64  # [Q x 4 x 3] segment corners
    normal: F64  # [Q x 3]
    two_sided: npt.NDArray[np.bool_]
    texel_m: F64  # [Q] metres per texel of the face texture (level 0)
    face: list[Face]
    key: list[TexKey]

    def shifted(self, offset: F64) -> _Quads:
        """Return the same quads translated by ``offset`` (3-vector)."""
        if not np.any(offset):
            return self
        return replace(self, p0=self.p0 + offset, corners=self.corners + offset)


def _key(face: Face, width: float, height: float) -> TexKey:
    return (face.family, face.seed, round(width, 3), round(height, 3), round(face.shade, 3))


def _split(faces: list[Face], segment_m: float, tex_sizes: dict[TexKey, int] | None = None) -> _Quads:
    p0, u, v, corners, normal, two, texel, face, key = [], [], [], [], [], [], [], [], []
    for f in faces:
        c = f.corners
        du_face, dv_face = c[1] - c[0], c[3] - c[0]
        width, height = float(np.linalg.norm(du_face)), float(np.linalg.norm(dv_face))
        n_vec = np.cross(dv_face, du_face)
        n_vec /= np.linalg.norm(n_vec)
        k = _key(f, width, height)
        tex_w = tex_sizes[k] if tex_sizes and k in tex_sizes else texture_size_px(get_family(f.family), width)
        n = max(1, int(np.ceil(width / segment_m)))
        du = du_face / n
        for i in range(n):
            tl = c[0] + du * i
            bl = c[3] + du * i
            corners.append(np.stack([tl, tl + du, bl + du, bl]))
            p0.append(c[0])
            u.append(du_face)
            v.append(dv_face)
            normal.append(n_vec)
            two.append(f.two_sided)
            texel.append(width / tex_w)
            face.append(f)
            key.append(k)
    if not face:
        return _Quads(
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros((0, 4, 3)),
            np.zeros((0, 3)),
            np.zeros(0, bool),
            np.zeros(0),
            [],
            [],
        )
    return _Quads(
        np.asarray(p0),
        np.asarray(u),
        np.asarray(v),
        np.asarray(corners),
        np.asarray(normal),
        np.asarray(two, bool),
        np.asarray(texel),
        face,
        key,
    )


_SHARED: OrderedDict[TexKey, list[U8]] = OrderedDict()
_SHARED_SIZE = 400


def _shared_texture(key: TexKey, face: Face) -> list[U8]:
    """Return the mip pyramid of a face's texture; cached across renderers (textures are deterministic)."""
    levels = _SHARED.get(key)
    if levels is not None:
        _SHARED.move_to_end(key)
        return levels
    w_m, h_m = face.size_m
    tex = make_texture(get_family(face.family), face.seed, w_m, h_m)
    if face.shade != 1.0:
        tex[..., :3] = np.clip(tex[..., :3].astype(np.float32) * face.shade, 0, 255).astype(np.uint8)
    levels = _pyramid(tex)
    for level in levels:
        level.setflags(write=False)
    _SHARED[key] = levels
    while len(_SHARED) > _SHARED_SIZE:
        _SHARED.popitem(last=False)
    return levels


_GROUND_CACHE: OrderedDict[tuple[int, tuple[int, ...], float, bytes], list[U8]] = OrderedDict()


def _ground_pyramid(ground: GroundMap) -> list[U8]:
    """Return the mip pyramid of a world's ground texture (the last one is cached across renderers)."""
    digest = hashlib.sha1(ground.dirt.tobytes())
    digest.update(repr(ground.patches).encode())
    key = (ground.seed, ground.dirt.shape, ground.resolution, digest.digest())
    levels = _GROUND_CACHE.get(key)
    if levels is None:
        texture = compose_ground(ground.dirt, ground.resolution, ground.seed)
        if ground.patches:
            texture = apply_ground_patches(texture, ground.origin, ground.patches)
        levels = _pyramid(texture, min_size=64)[:6]
        for level in levels:
            level.setflags(write=False)
        _GROUND_CACHE[key] = levels
        while len(_GROUND_CACHE) > 1:
            _GROUND_CACHE.popitem(last=False)
    return levels


def _clip_near(poly: F64, near: float) -> F64:
    """Clip a convex polygon ``[N x 3]`` (camera frame) to ``z >= near`` (Sutherland-Hodgman)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out) if out else np.zeros((0, 3))


def _pyramid(image: U8, min_size: int = 8) -> list[U8]:
    levels = [image]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        levels.append(np.asarray(cv2.pyrDown(levels[-1]), np.uint8))
    return levels


class Renderer:
    """Render colour images of a world from camera poses.

    Args:
        world: the world to render.
        intrinsics: pinhole intrinsics of the output image (its size is the output size).
        config: renderer settings.
    """

    def __init__(
        self, world: World, intrinsics: CameraIntrinsics, config: RenderConfig | None = None
    ) -> None:
        self.world = world
        self.intrinsics = intrinsics
        self.config = config or RenderConfig()
        self.K = intrinsics.matrix
        self.K_inv = np.linalg.inv(self.K)
        self._quads = _split(world.faces, self.config.segment_m)
        self._textures: dict[TexKey, list[U8]] = {}
        self._xs = np.arange(intrinsics.width, dtype=np.float32)
        self._ys = np.arange(intrinsics.height, dtype=np.float32)
        self._ground: list[U8] | None = None
        self._occluder_quads: dict[tuple[int, int], _Quads] = {}

    # ---------------------------------------------------------------- textures
    def set_texture(self, face: Face, texture: npt.ArrayLike) -> None:
        """Use ``texture`` (uint8 ``H x W x 4`` RGBA or ``H x W x 3`` RGB) for ``face``, not its family's."""
        tex = np.asarray(texture, np.uint8)
        if tex.ndim != 3 or tex.shape[2] not in (3, 4):
            raise ValueError(f"texture must be H x W x 3 or H x W x 4 uint8, got shape {tex.shape}")
        if tex.shape[2] == 3:
            tex = np.dstack([tex, np.full(tex.shape[:2], 255, np.uint8)])
        width, height = face.size_m
        key = _key(face, width, height)
        self._textures[key] = _pyramid(np.ascontiguousarray(tex))
        sizes = {k: v[0].shape[1] for k, v in self._textures.items()}
        self._quads = _split(self.world.faces, self.config.segment_m, sizes)

    def _texture(self, key: TexKey, face: Face) -> list[U8]:
        levels = self._textures.get(key)
        if levels is not None:
            return levels
        return _shared_texture(key, face)

    def _ground_levels(self) -> list[U8]:
        """Compose (once) the world's ground texture from hashed, rotated grass and dirt tiles."""
        if self._ground is None:
            self._ground = _ground_pyramid(self.world.ground)
        return self._ground

    # ---------------------------------------------------------------- render
    def render(self, T_world_camera: npt.ArrayLike, time_s: float = 0.0) -> U8:
        """Return the ``H x W x 3`` uint8 RGB image seen by a camera at ``T_world_camera`` at ``time_s``."""
        return self.render_with_depth(T_world_camera, time_s)[0]

    def render_with_depth(self, T_world_camera: npt.ArrayLike, time_s: float = 0.0) -> tuple[U8, F32]:
        """Return the image and its inverse-depth buffer (``1/z`` in the camera frame, 0 for sky)."""
        T_wc = np.asarray(T_world_camera, np.float64)
        T_cw = invert(T_wc)
        h, w = self.intrinsics.height, self.intrinsics.width
        image = np.empty((h, w, 3), np.uint8)
        zbuf = np.zeros((h, w), np.float32)
        self._draw_background(image, zbuf, T_wc)
        self._draw_quads(image, zbuf, self._quads, T_cw, T_wc[:3, 3])
        for i, occ in enumerate(self.world.occluders):
            k, offset = occ.state_at(time_s)
            quads = self._occluder_quads.get((i, k))
            if quads is None:
                quads = _split(occ.anchor_faces(k), self.config.segment_m)
                self._occluder_quads[(i, k)] = quads
            self._draw_quads(
                image, zbuf, quads.shifted(np.array([offset[0], offset[1], 0.0])), T_cw, T_wc[:3, 3]
            )
        return image, zbuf

    def _draw_background(self, image: U8, zbuf: F32, T_wc: F64) -> None:
        """Draw the sky gradient (coarse, upsampled) and the textured ground plane ``z = 0``."""
        h, w = zbuf.shape
        A = T_wc[:3, :3] @ self.K_inv  # pixel -> world ray direction
        cam = T_wc[:3, 3]
        # sky gradient from the elevation of the rays, on a coarse grid
        step = 8
        gx = np.arange(0, w + step, step, dtype=np.float64)
        gy = np.arange(0, h + step, step, dtype=np.float64)
        rays = (
            A[:, 0, None, None] * gx[None, None, :]
            + A[:, 1, None, None] * gy[None, :, None]
            + A[:, 2, None, None]
        )
        elev = rays[2] / np.linalg.norm(rays, axis=0)
        f = np.clip(elev * 2.5, 0.0, 1.0)[..., None]
        zen = np.asarray(self.world.sky_zenith, np.float64)
        hor = np.asarray(self.world.sky_horizon, np.float64)
        coarse = (hor + f * (zen - hor)).astype(np.float32)
        sky = cv2.resize(coarse, (len(gx) * step, len(gy) * step), interpolation=cv2.INTER_LINEAR)
        off = step // 2
        image[:] = sky[off : off + h, off : off + w].astype(np.uint8)
        if cam[2] <= 0 or A[2, 1] >= 0:
            return
        # ground rows: below the horizon dz(x, y) = 0 at the image borders
        y_h = [-(A[2, 0] * x + A[2, 2]) / A[2, 1] for x in (0.0, w - 1.0)]
        top = int(np.clip(np.floor(min(y_h)), 0, h))
        if top < h:
            self._draw_ground(image, zbuf, A, T_wc, top)

    def _draw_ground(self, image: U8, zbuf: F32, A: F64, T_wc: F64, top: int) -> None:
        h, w = zbuf.shape
        cam = T_wc[:3, 3]
        gmap = self.world.ground
        texel = GROUND_TEXEL_M
        # 1/z of the ground plane is affine in the pixel: 1/z = -dz / cam_z
        inv_z = np.float32(-A[2, 0] / cam[2]) * self._xs[None, :] + (
            np.float32(-A[2, 1] / cam[2]) * self._ys[top:, None] + np.float32(-A[2, 2] / cam[2])
        )
        ground = inv_z > np.float32(1.0 / self.config.ground_far)
        # homography ground texel (u, v) -> pixel
        T_cw = invert(T_wc)
        R, t = T_cw[:3, :3], T_cw[:3, 3]
        H = self.K @ np.column_stack(
            [R[:, 0] * texel, R[:, 1] * texel, R[:, 0] * gmap.origin[0] + R[:, 1] * gmap.origin[1] + t]
        )
        levels = self._ground_levels()
        z_rows = 1.0 / np.maximum(inv_z[:, w // 2], 1e-6)
        ratio = (
            z_rows
            / (self.intrinsics.fx * texel)
            * np.sqrt(np.maximum(z_rows * np.abs(A[2, 1]) * self.intrinsics.fy / cam[2], 1.0))
        )
        level = np.clip(np.floor(np.log2(np.maximum(ratio, 1.0))), 0, len(levels) - 1).astype(int)
        out = np.empty((h - top, w, 3), np.uint8)
        start, n_rows = 0, h - top
        while start < n_rows:
            lv = int(level[start])
            end = start + 1
            while end < n_rows and level[end] == lv:
                end += 1
            s = 2.0**lv
            S = np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])
            M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -(top + start)], [0.0, 0.0, 1.0]]) @ H @ S
            out[start:end] = cv2.warpPerspective(
                levels[lv], M, (w, end - start), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
            )
            start = end
        haze_start = np.float32(1.0 / (0.35 * self.config.ground_far))
        rows = np.nonzero((inv_z < haze_start).any(axis=1))[0]
        if len(rows):
            r1 = int(rows[-1]) + 1
            z = 1.0 / np.maximum(inv_z[:r1], 1e-6)
            haze = np.clip((z - 0.35 * self.config.ground_far) / (0.65 * self.config.ground_far), 0, 1)[
                ..., None
            ]
            hor = np.asarray(self.world.sky_horizon, np.float32)
            out[:r1] = (out[:r1] + haze * (hor - out[:r1])).astype(np.uint8)
        np.copyto(image[top:], out, where=ground[..., None])
        np.copyto(zbuf[top:], inv_z, where=ground)

    def _draw_quads(self, image: U8, zbuf: F32, quads: _Quads, T_cw: F64, cam: F64) -> None:
        if not quads.face:
            return
        cfg = self.config
        h, w = zbuf.shape
        K = self.K
        R, t = T_cw[:3, :3], T_cw[:3, 3]
        pc = quads.corners @ R.T + t  # [Q x 4 x 3]
        z = pc[..., 2]
        zmin, zmax = z.min(axis=1), z.max(axis=1)
        facing = np.einsum("qi,qi->q", quads.normal, cam[None, :] - quads.p0) > 1e-6
        keep = (zmax > cfg.near) & (zmin < cfg.far) & (quads.two_sided | facing)
        front = zmin > cfg.near
        with np.errstate(divide="ignore", invalid="ignore"):
            px = K[0, 0] * pc[..., 0] / z + K[0, 2]
            py = K[1, 1] * pc[..., 1] / z + K[1, 2]
        bx0, bx1 = np.floor(px.min(axis=1)), np.ceil(px.max(axis=1)) + 1
        by0, by1 = np.floor(py.min(axis=1)), np.ceil(py.max(axis=1)) + 1
        keep &= ~(front & ((bx1 < 0) | (bx0 > w) | (by1 < 0) | (by0 > h)))
        idx = np.nonzero(keep)[0]
        if len(idx) == 0:
            return
        idx = idx[np.argsort(np.maximum(zmin[idx], cfg.near))]
        # plane n.X = d (camera frame): 1/z = (n^T K^-1 p) / d, affine in the pixel p
        n_c = quads.normal[idx] @ R.T
        p0_c = quads.p0[idx] @ R.T + t
        dist = np.einsum("qi,qi->q", n_c, p0_c)
        g = (n_c @ self.K_inv) / np.where(np.abs(dist) < 1e-9, 1e-9, dist)[:, None]
        u_c = quads.u[idx] @ R.T
        v_c = quads.v[idx] @ R.T
        texel_m = quads.texel_m[idx]
        z_ref = np.sqrt(np.maximum(zmin[idx], cfg.near) * zmax[idx])
        level = np.floor(np.log2(np.maximum(z_ref / self.intrinsics.fx / texel_m, 1.0))).astype(int)
        for j, q in enumerate(idx):
            if front[q]:
                x0, x1, y0, y1 = bx0[q], bx1[q], by0[q], by1[q]
                near_z = zmin[q]
            else:
                poly = _clip_near(pc[q], cfg.near)
                if len(poly) < 3:
                    continue
                proj_x = K[0, 0] * poly[:, 0] / poly[:, 2] + K[0, 2]
                proj_y = K[1, 1] * poly[:, 1] / poly[:, 2] + K[1, 2]
                x0, x1 = np.floor(proj_x.min()), np.ceil(proj_x.max()) + 1
                y0, y1 = np.floor(proj_y.min()), np.ceil(proj_y.max()) + 1
                near_z = cfg.near
            ix0, iy0 = max(0, int(x0)), max(0, int(y0))
            ix1, iy1 = min(w, int(x1)), min(h, int(y1))
            if ix1 <= ix0 or iy1 <= iy0 or abs(dist[j]) < 1e-6:
                continue
            zsub = zbuf[iy0:iy1, ix0:ix1]
            if float(zsub.min()) > 1.0 / near_z:  # fully hidden behind nearer surfaces
                continue
            gj = g[j].astype(np.float32)
            inv_z = gj[0] * self._xs[None, ix0:ix1] + (gj[1] * self._ys[iy0:iy1, None] + gj[2])
            levels = self._texture(quads.key[q], quads.face[q])
            tex_h, tex_w = levels[0].shape[:2]
            lv = min(int(level[j]), len(levels) - 1)
            s = 2.0**lv
            H = K @ np.column_stack([u_c[j] / tex_w, v_c[j] / tex_h, p0_c[j]])
            H[0] -= ix0 * H[2]
            H[1] -= iy0 * H[2]
            if lv:
                H = H @ np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])
            warped = cv2.warpPerspective(
                levels[lv],
                H,
                (ix1 - ix0, iy1 - iy0),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(0, 0, 0, 0),
            )
            mask = (warped[..., 3] > 127) & (inv_z > zsub)
            np.copyto(zsub, inv_z, where=mask)
            np.copyto(image[iy0:iy1, ix0:ix1], warped[..., :3], where=mask[..., None])
