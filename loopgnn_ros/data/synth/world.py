"""Seeded world layouts: textured facades, boxes, hedges, fences and tree lines around a drive network.

Objects keep clear of the network (the vehicle never drives through them). Perceptual aliasing is built
in: a few *motifs* (small groups of objects of fixed families in a fixed arrangement) are placed at
several distinct places, and every family appears many times; each placement still has its own texture
instance with unique details. Exact copies, the aliasing that fools RANSAC, are added afterwards at the
world's aliasing level (:mod:`loopgnn_ros.data.synth.replicas`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.data.synth.ground import GroundPatch
from loopgnn_ros.data.synth.textures import fractal_noise

__all__ = ["Face", "GroundMap", "Occluder", "World", "WorldObject", "box_faces", "build_world", "wall_face"]

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]

_RES = 0.25  # metres per cell of the layout rasters


@dataclass(frozen=True)
class Face:
    """A textured rectangle.

    Attributes:
        corners: ``[4 x 3]`` world corners top-left, top-right, bottom-right, bottom-left as seen from the
            front; the front normal is ``(BL - TL) x (TR - TL)``.
        family: texture family name.
        seed: texture instance seed.
        two_sided: drawn from behind too (walls, fences, billboards); boxes are one-sided.
        shade: brightness factor baked into the texture (sun direction).
        object_id: the object this face belongs to (-1 for dynamic occluders).
    """

    corners: F64
    family: str
    seed: int
    two_sided: bool = False
    shade: float = 1.0
    object_id: int = -1

    @property
    def normal(self) -> F64:
        """Return the unit front normal."""
        n = np.cross(self.corners[3] - self.corners[0], self.corners[1] - self.corners[0])
        return np.asarray(n / np.linalg.norm(n), np.float64)

    @property
    def size_m(self) -> tuple[float, float]:
        """Return ``(width, height)`` in metres."""
        c = self.corners
        return float(np.linalg.norm(c[1] - c[0])), float(np.linalg.norm(c[3] - c[0]))


@dataclass(frozen=True)
class WorldObject:
    """A placed object: a box (building, container, hedge) or a wall (fence, wall, tree line)."""

    id: int
    kind: str
    family: str
    center: F64
    yaw: float
    size: tuple[float, float, float]
    motif: int = -1


@dataclass(frozen=True)
class GroundMap:
    """Ground layout: a raster of track (dirt) weight, the ground tile seed and copied discs (replicas)."""

    dirt: F32
    origin: F64
    resolution: float
    seed: int
    patches: tuple[GroundPatch, ...] = ()


@dataclass(frozen=True)
class Occluder:
    """A dynamic occluder that stands at one of its anchors, moving to the next one every ``period_s``.

    People also walk back and forth by ``walk_m`` along their facing direction.
    """

    family: str
    seed: int
    anchors: F64
    yaws: F64
    size: tuple[float, float, float]
    period_s: float
    phase_s: float
    walk_m: float

    def state_at(self, time_s: float) -> tuple[int, F64]:
        """Return ``(anchor index, xy offset from the anchor)`` at ``time_s``."""
        k = int((time_s + self.phase_s) // self.period_s) % len(self.anchors)
        if self.walk_m <= 0:
            return k, np.zeros(2)
        yaw = float(self.yaws[k])
        u = ((time_s + self.phase_s) / (2 * self.walk_m / 1.2)) % 2.0
        tri = u if u < 1.0 else 2.0 - u
        return k, (tri - 0.5) * self.walk_m * np.array([np.cos(yaw), np.sin(yaw)])

    def anchor_faces(self, k: int) -> list[Face]:
        """Return the occluder's faces standing at anchor ``k`` (before any walking offset)."""
        w, d, h = self.size
        center, yaw = self.anchors[k], float(self.yaws[k])
        if d <= 0:
            return [wall_face(center, yaw, (w, h), self.family, self.seed * 7 + k)]
        return box_faces(center, yaw, (w, d, h), self.family, self.seed * 7 + k, with_top=True)

    def faces_at(self, time_s: float) -> list[Face]:
        """Return the occluder's faces at ``time_s``."""
        k, offset = self.state_at(time_s)
        shift = np.array([offset[0], offset[1], 0.0])
        return [replace(f, corners=f.corners + shift) for f in self.anchor_faces(k)]


@dataclass
class World:
    """Static faces, the objects they came from, the ground, sky colours and dynamic occluders."""

    faces: list[Face]
    objects: list[WorldObject]
    ground: GroundMap
    occluders: list[Occluder] = field(default_factory=list)
    sky_zenith: tuple[int, int, int] = (70, 120, 200)
    sky_horizon: tuple[int, int, int] = (200, 215, 230)

    def faces_at(self, time_s: float) -> list[Face]:
        """Return the dynamic faces at ``time_s``."""
        return [f for occ in self.occluders for f in occ.faces_at(time_s)]


def _sun_shade(normal: F64, sun: F64) -> float:
    return float(0.72 + 0.38 * max(0.0, float(normal @ sun)))


def wall_face(
    center: F64,
    yaw: float,
    size: tuple[float, float],
    family: str,
    seed: int,
    *,
    shade: float = 1.0,
    object_id: int = -1,
) -> Face:
    """Return a two-sided upright rectangle of ``size = (width, height)`` along ``yaw``, facing right."""
    width, height = size
    r = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    c = np.array([center[0], center[1], 0.0])
    up = np.array([0.0, 0.0, height])
    hw = 0.5 * width * r
    corners = np.stack([c - hw + up, c + hw + up, c + hw, c - hw])
    return Face(corners, family, seed, two_sided=True, shade=shade, object_id=object_id)


def box_faces(
    center: F64,
    yaw: float,
    size: tuple[float, float, float],
    family: str,
    seed: int,
    *,
    sun: F64 | None = None,
    with_top: bool = False,
    object_id: int = -1,
) -> list[Face]:
    """Return the outward faces of a box of ``size = (width along yaw, depth, height)`` on the ground."""
    w, d, h = size
    ex = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    ey = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    c = np.array([center[0], center[1], 0.0])
    faces = []
    for i, (n, half_n, half_w) in enumerate(
        ((ex, w / 2, d / 2), (ey, d / 2, w / 2), (-ex, w / 2, d / 2), (-ey, d / 2, w / 2))
    ):
        right = np.cross(-n, ez)
        fc = c + n * half_n
        corners = np.stack(
            [
                fc - right * half_w + ez * h,
                fc + right * half_w + ez * h,
                fc + right * half_w,
                fc - right * half_w,
            ]
        )
        shade = _sun_shade(n, sun) if sun is not None else 1.0
        faces.append(Face(corners, family, seed * 16 + i, shade=shade, object_id=object_id))
    if with_top:
        top = c + ez * h
        corners = np.stack(
            [
                top - ex * w / 2 + ey * d / 2,
                top + ex * w / 2 + ey * d / 2,
                top + ex * w / 2 - ey * d / 2,
                top - ex * w / 2 - ey * d / 2,
            ]
        )
        faces.append(Face(corners, family, seed * 16 + 4, shade=1.05, object_id=object_id))
    return faces


# kind -> (families, width range, depth range (0 = wall), height range, clearance m)
_KINDS: dict[
    str, tuple[tuple[str, ...], tuple[float, float], tuple[float, float], tuple[float, float], float]
] = {
    "building": (
        ("brick_red", "brick_yellow", "plaster_cream", "plaster_grey", "concrete", "shed_metal"),
        (8.0, 18.0),
        (6.0, 12.0),
        (4.5, 10.0),
        4.0,
    ),
    "container": (
        ("container_blue", "container_red", "container_green"),
        (6.1, 12.2),
        (2.44, 2.44),
        (2.6, 2.6),
        3.5,
    ),
    "hedge": (("hedge",), (4.0, 12.0), (1.0, 1.5), (1.8, 2.4), 3.0),
    "fence": (("fence_wood",), (6.0, 15.0), (0.0, 0.0), (1.6, 2.0), 3.0),
    "wall": (("concrete", "brick_red", "brick_yellow"), (5.0, 12.0), (0.0, 0.0), (2.2, 3.0), 3.0),
    "trees": (("treeline",), (10.0, 25.0), (0.0, 0.0), (7.0, 12.0), 6.0),
}
_KIND_WEIGHTS = {"building": 0.34, "container": 0.2, "hedge": 0.14, "fence": 0.12, "wall": 0.1, "trees": 0.1}


class _Layout:
    """Rasters of the distance to the network and of occupied ground, for placement tests."""

    def __init__(self, network: tuple[F64, ...], margin: float) -> None:
        pts = np.vstack(network)
        self.origin = pts.min(axis=0) - margin
        extent = pts.max(axis=0) + margin - self.origin
        self.shape = (int(extent[1] / _RES) + 1, int(extent[0] / _RES) + 1)
        road = np.full(self.shape, 255, np.uint8)
        for poly in network:
            cv2.polylines(road, [self._px(poly).astype(np.int32)], False, 0, 1)
        self.distance = cv2.distanceTransform(road, cv2.DIST_L2, 5) * _RES
        self.occupied = np.zeros(self.shape, np.uint8)

    def _px(self, xy: F64) -> F64:
        return (np.asarray(xy) - self.origin) / _RES

    def bounds(self) -> tuple[F64, F64]:
        return self.origin, self.origin + np.array(self.shape[::-1]) * _RES

    def footprint(self, center: F64, yaw: float, w: float, d: float) -> F64:
        d = max(d, 0.4)
        ex = np.array([np.cos(yaw), np.sin(yaw)])
        ey = np.array([-np.sin(yaw), np.cos(yaw)])
        return np.stack(
            [center + sx * ex * w / 2 + sy * ey * d / 2 for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        )

    def fits(self, poly: F64, clearance: float) -> bool:
        mask = np.zeros(self.shape, np.uint8)
        px = self._px(poly)
        if px.min() < 0 or px[:, 0].max() >= self.shape[1] or px[:, 1].max() >= self.shape[0]:
            return False
        cv2.fillPoly(mask, [np.round(px).astype(np.int32)], 1)
        inside = mask.astype(bool)
        return bool(
            inside.any() and self.distance[inside].min() > clearance and not self.occupied[inside].any()
        )

    def occupy(self, poly: F64, pad: float = 0.8) -> None:
        c = poly.mean(axis=0)
        grown = c + (poly - c) * (1.0 + 2 * pad / max(1.0, float(np.linalg.norm(poly[0] - poly[2]))))
        cv2.fillPoly(self.occupied, [np.round(self._px(grown)).astype(np.int32)], 1)


def _object_faces(obj: WorldObject, seed: int, sun: F64) -> list[Face]:
    w, d, h = obj.size
    if d <= 0:
        return [
            wall_face(
                obj.center,
                obj.yaw,
                (w, h),
                obj.family,
                seed,
                shade=_sun_shade(np.array([-np.sin(obj.yaw), np.cos(obj.yaw), 0.0]), sun) * 0.5 + 0.5,
                object_id=obj.id,
            )
        ]
    return box_faces(
        obj.center, obj.yaw, (w, d, h), obj.family, seed, sun=sun, with_top=h < 2.0, object_id=obj.id
    )


def _road_frame(rng: np.random.Generator, network: tuple[F64, ...]) -> tuple[F64, F64]:
    lengths = np.array([len(p) for p in network], np.float64)
    poly = network[int(rng.choice(len(network), p=lengths / lengths.sum()))]
    i = int(rng.integers(1, len(poly) - 1))
    tangent = poly[i + 1] - poly[i - 1]
    return poly[i], tangent / (np.linalg.norm(tangent) + 1e-9)


def _random_object(rng: np.random.Generator, kind: str) -> tuple[str, tuple[float, float, float]]:
    families, wr, dr, hr, _ = _KINDS[kind]
    fam = str(rng.choice(families))
    return fam, (float(rng.uniform(*wr)), float(rng.uniform(*dr)), float(rng.uniform(*hr)))


@dataclass
class _Placer:
    """Objects placed so far on a layout, each only where its footprint fits."""

    layout: _Layout
    objects: list[WorldObject] = field(default_factory=list)

    def place(
        self,
        kind: str,
        fam: str,
        center: F64,
        yaw: float,
        size: tuple[float, float, float],
        *,
        motif: int = -1,
        commit: bool = True,
    ) -> bool:
        """Place an object if its footprint fits (only test the fit when ``commit`` is False)."""
        poly = self.layout.footprint(center, yaw, size[0], size[1])
        if not self.layout.fits(poly, _KINDS[kind][4]):
            return False
        if commit:
            self.layout.occupy(poly)
            self.objects.append(
                WorldObject(len(self.objects), kind, fam, np.asarray(center, np.float64), yaw, size, motif)
            )
        return True


def build_world(
    network: tuple[F64, ...],
    rng: np.random.Generator,
    *,
    density: float = 1.0,
    n_occluders: int = 6,
    n_motifs: int = 4,
) -> World:
    """Place objects around ``network`` (a tuple of ``[N x 2]`` centrelines) and return the world."""
    layout = _Layout(network, margin=35.0)
    sun_az = rng.uniform(0, 2 * np.pi)
    sun = np.array([np.cos(sun_az) * 0.77, np.sin(sun_az) * 0.77, 0.64])
    placer = _Placer(layout)
    for m in range(n_motifs):
        _place_motif(placer, m, network, rng)
    _place_singles(placer, network, rng, density)
    lo, hi = layout.bounds()
    for _ in range(int(density * 60)):  # background
        kind = str(rng.choice(["building", "trees", "container", "hedge"], p=[0.45, 0.3, 0.15, 0.1]))
        fam, size = _random_object(rng, kind)
        placer.place(kind, fam, rng.uniform(lo + 5, hi - 5), float(rng.uniform(0, np.pi)), size)
    objects = placer.objects
    faces = [f for obj in objects for f in _object_faces(obj, int(rng.integers(2**31)), sun)]
    faces += _treeline(lo, hi, rng)
    ground = _ground_map(layout, rng)
    occluders = _occluders(layout, network, rng, n_occluders)
    return World(
        faces=faces,
        objects=objects,
        ground=ground,
        occluders=occluders,
        sky_zenith=_rgb(rng.uniform([55, 100, 180], [90, 140, 220])),
        sky_horizon=_rgb(rng.uniform([190, 200, 215], [215, 225, 240])),
    )


def _place_motif(placer: _Placer, motif: int, network: tuple[F64, ...], rng: np.random.Generator) -> None:
    """Place one motif: the same arrangement of families at up to three distinct places (aliasing)."""
    members = []
    u = 0.0
    side_gap = float(rng.uniform(4.5, 7.0))
    for _ in range(int(rng.integers(2, 4))):
        kind = str(rng.choice(["building", "container", "hedge", "wall"]))
        fam, size = _random_object(rng, kind)
        members.append((kind, fam, size, u + size[0] / 2, side_gap + max(size[1], 0.4) / 2))
        u += size[0] + float(rng.uniform(1.5, 4.0))
    placed: list[F64] = []
    for _ in range(60):
        if len(placed) >= 3:
            break
        origin, tangent = _road_frame(rng, network)
        if any(np.linalg.norm(origin - p) < 30.0 for p in placed):
            continue
        side = float(rng.choice([-1.0, 1.0]))
        normal = side * np.array([-tangent[1], tangent[0]])
        yaw = float(np.arctan2(tangent[1], tangent[0]))
        spots = [(k, f, s, origin + tangent * (a - u / 2) + normal * b) for k, f, s, a, b in members]
        if all(placer.place(k, f, c, yaw, s, commit=False) for k, f, s, c in spots):
            for k, f, s, c in spots:
                placer.place(k, f, c, yaw, s, motif=motif)
            placed.append(origin)


def _place_singles(
    placer: _Placer, network: tuple[F64, ...], rng: np.random.Generator, density: float
) -> None:
    """Place single objects along the road, about one per ``2 / density`` metres of centreline."""
    kinds = list(_KIND_WEIGHTS)
    weights = np.array([_KIND_WEIGHTS[k] for k in kinds])
    total_len = sum(float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in network)
    for _ in range(int(density * total_len / 2.0)):
        kind = str(rng.choice(kinds, p=weights / weights.sum()))
        fam, size = _random_object(rng, kind)
        origin, tangent = _road_frame(rng, network)
        side = float(rng.choice([-1.0, 1.0]))
        normal = side * np.array([-tangent[1], tangent[0]])
        dist = _KINDS[kind][4] + max(size[1], 0.4) / 2 + float(rng.uniform(0.3, 6.0))
        yaw = float(np.arctan2(tangent[1], tangent[0])) + float(rng.normal(0, 0.12))
        if rng.random() < 0.15:
            yaw += np.pi / 2
        placer.place(kind, fam, origin + normal * dist + tangent * rng.uniform(-3, 3), yaw, size)


def _treeline(lo: F64, hi: F64, rng: np.random.Generator) -> list[Face]:
    """Return the tree line around the world that closes the horizon."""
    faces: list[Face] = []
    corners = [lo + 2, np.array([hi[0] - 2, lo[1] + 2]), hi - 2, np.array([lo[0] + 2, hi[1] - 2])]
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        length = float(np.linalg.norm(b - a))
        n_seg = max(1, int(length / 18.0))
        direction = (b - a) / length
        for seg in range(n_seg):
            c = a + direction * (seg + 0.5) * length / n_seg
            faces.append(
                wall_face(
                    c,
                    float(np.arctan2(direction[1], direction[0])),
                    (length / n_seg + 0.5, float(rng.uniform(9.0, 15.0))),
                    "treeline",
                    int(rng.integers(2**31)),
                )
            )
    return faces


def _rgb(values: F64) -> tuple[int, int, int]:
    return int(values[0]), int(values[1]), int(values[2])


def _ground_map(layout: _Layout, rng: np.random.Generator) -> GroundMap:
    h, w = layout.shape
    track = np.clip((3.6 - layout.distance) / 1.5, 0.0, 1.0)
    patches = np.clip((fractal_noise(rng, h, w, 60, octaves=3) - 1.0) * 1.5, 0.0, 1.0)
    dirt = np.maximum(track, patches).astype(np.float32)
    return GroundMap(dirt=dirt, origin=layout.origin.copy(), resolution=_RES, seed=int(rng.integers(2**31)))


def _occluders(
    layout: _Layout, network: tuple[F64, ...], rng: np.random.Generator, count: int
) -> list[Occluder]:
    out: list[Occluder] = []
    for i in range(count):
        person = i % 2 == 0
        fam = "person" if person else "crate"
        size = (0.6, 0.0, 1.75) if person else (1.0, 1.0, 1.0)
        anchors: list[F64] = []
        yaws: list[float] = []
        for _ in range(40):
            if len(anchors) >= 3:
                break
            origin, tangent = _road_frame(rng, network)
            normal = float(rng.choice([-1.0, 1.0])) * np.array([-tangent[1], tangent[0]])
            c = origin + normal * rng.uniform(2.6, 3.6)
            yaw = float(np.arctan2(tangent[1], tangent[0]))
            if layout.fits(layout.footprint(c, yaw, size[0] + 0.6, max(size[1], 0.6)), 2.0):
                anchors.append(c)
                yaws.append(yaw)
        if anchors:
            out.append(
                Occluder(
                    fam,
                    int(rng.integers(2**31)),
                    np.asarray(anchors),
                    np.asarray(yaws),
                    size,
                    period_s=float(rng.uniform(15.0, 30.0)),
                    phase_s=float(rng.uniform(0, 30.0)),
                    walk_m=float(rng.uniform(2.0, 5.0)) if person else 0.0,
                )
            )
    return out
