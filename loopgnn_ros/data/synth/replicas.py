"""Replica aliasing: exact copies of objects and motifs elsewhere, and stretches of weak, repetitive texture.

Real perceptual aliasing that fools RANSAC comes in two forms, and a world at aliasing level ``moderate``
or ``heavy`` gets both:

- **Geometrically consistent copies.** Mass-produced objects and prefab arrangements: whole motifs and
  single roadside objects are copied, face by face (same geometry, same texture instance, same details),
  to other parts of the network at least :data:`MIN_SEPARATION_M` away, often approached from the other
  direction. Two views of a copy and its original satisfy one epipolar geometry.
- **Weak, repetitive texture.** Runs of identical bare-wall or trimmed-hedge panels line the road; they
  give few matches, most of them on a repeated pattern, and each run has an identical twin elsewhere.

Level ``none`` returns the world unchanged, so today's worlds stay bit for bit what they were: the
replicas use their own random stream and only ever add faces.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.data.synth.ground import GroundPatch
from loopgnn_ros.data.synth.world import Face, World, WorldObject, _Layout, _road_frame, wall_face

__all__ = ["ALIASING_LEVELS", "MIN_SEPARATION_M", "AliasingLevel", "Replica", "add_replicas"]

F64 = npt.NDArray[np.float64]

#: closest distance between an original and its copy (centroid to centroid)
MIN_SEPARATION_M = 30.0
_NEAR_ROAD_M = 12.0  # single objects this close to a centreline are candidates for copying
_COPY_KINDS = ("building", "container", "wall", "fence", "hedge")
_WEAK_FAMILIES = ("wall_bare", "hedge_trim")
_WEAK_FRACTION = 0.5  # a weak stretch (and its twin) keeps the panels that fit, if at least this many do
_GRAVEL = (132, 124, 112)  # plain ground under a weak-texture stretch
_FREE, _OCCLUDER = -1, -2  # owner raster: free ground, an occluder's anchor


@dataclass(frozen=True)
class AliasingLevel:
    """How much replica aliasing a world gets.

    Attributes:
        motif_copies: extra placements of every motif.
        object_copies: single roadside objects that get one copy each.
        weak_stretches: runs of identical weak-texture panels, each placed twice.
        stretch_m: length of one run along the road.
        districts: discs of roadside around a random road point copied whole, ground included.
        district_m: radius of a district.
    """

    motif_copies: int = 0
    object_copies: int = 0
    weak_stretches: int = 0
    stretch_m: float = 30.0
    districts: int = 0
    district_m: float = 14.0


ALIASING_LEVELS: dict[str, AliasingLevel] = {
    "none": AliasingLevel(),
    "moderate": AliasingLevel(motif_copies=1, object_copies=6, weak_stretches=1),
    "heavy": AliasingLevel(motif_copies=2, object_copies=14, weak_stretches=2, districts=3),
}


@dataclass(frozen=True)
class Replica:
    """One copy: the objects it copies, the objects it made and the rigid motion between them.

    Attributes:
        sources: ids of the copied objects.
        copies: ids of the new objects, in the order of ``sources``.
        rotation: yaw of the motion in radians.
        translation: ``[2]`` translation of the motion (applied after the rotation about the origin).
    """

    sources: tuple[int, ...]
    copies: tuple[int, ...]
    rotation: float
    translation: F64

    def apply(self, xy: npt.ArrayLike) -> F64:
        """Map world ``[N x 2]`` (or ``[2]``) points of the original onto the copy."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        pts = np.asarray(xy, np.float64)
        return np.asarray(pts @ np.array([[c, s], [-s, c]]) + self.translation, np.float64)


def _nearest_frame(network: tuple[F64, ...], xy: F64) -> tuple[F64, F64]:
    """Return the centreline point nearest ``xy`` and the unit tangent there."""
    best: tuple[float, F64, F64] = (np.inf, xy, np.array([1.0, 0.0]))
    for poly in network:
        d = np.linalg.norm(poly - xy, axis=1)
        i = int(np.argmin(d))
        if d[i] < best[0]:
            j0, j1 = max(i - 1, 0), min(i + 1, len(poly) - 1)
            t = poly[j1] - poly[j0]
            best = (float(d[i]), poly[i], t / (np.linalg.norm(t) + 1e-9))
    return best[1], best[2]


class _Copier:
    """Places rigid copies of object groups beside the network, evicting unprotected roadside singles."""

    def __init__(self, world: World, network: tuple[F64, ...], rng: np.random.Generator) -> None:
        self.world = world
        self.network = network
        self.rng = rng
        self.layout = _Layout(network, margin=35.0)
        self.owner = np.full(self.layout.shape, _FREE, np.int32)
        self.protected: set[int] = {_OCCLUDER}
        self.faces = list(world.faces)
        self.objects = {o.id: o for o in world.objects}
        self.replicas: list[Replica] = []
        self.patches: list[GroundPatch] = []
        self._next_id = max(self.objects, default=-1) + 1
        for obj in world.objects:
            self._paint(self._footprint(obj), obj.id)
            if obj.motif >= 0:
                self.protected.add(obj.id)
        for occ in world.occluders:
            for anchor in occ.anchors:
                self._paint(self.layout.footprint(anchor, 0.0, 1.5, 1.5), _OCCLUDER)

    def _footprint(self, obj: WorldObject) -> F64:
        return self.layout.footprint(obj.center, obj.yaw, obj.size[0], obj.size[1])

    def _cells(self, poly: F64) -> tuple[tuple[slice, slice], npt.NDArray[np.bool_]] | None:
        """Return the raster window of ``poly`` and its cells there, or None if it leaves the layout."""
        px = self.layout._px(poly)
        h, w = self.layout.shape
        if px.min() < 0 or px[:, 0].max() >= w - 1 or px[:, 1].max() >= h - 1:
            return None
        x0, y0 = np.floor(px.min(axis=0)).astype(int)
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 1
        if x1 + 1 > w or y1 + 1 > h:  # the window would be clipped at the layout's edge
            return None
        local = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        cv2.fillPoly(local, [np.round(px - [x0, y0]).astype(np.int32)], 1)
        return (slice(y0, y1 + 1), slice(x0, x1 + 1)), local.astype(bool)

    def _paint(self, poly: F64, owner: int, pad: float = 0.8) -> None:
        c = poly.mean(axis=0)
        grown = c + (poly - c) * (1.0 + 2 * pad / max(1.0, float(np.linalg.norm(poly[0] - poly[2]))))
        cells = self._cells(grown)
        if cells is not None:
            window, mask = cells
            self.owner[window][mask] = owner

    def _evictions(self, polys: list[F64], clearance: float) -> set[int] | None:
        """Return the unprotected objects the footprints ``polys`` cover, or None if they cannot go there."""
        evict: set[int] = set()
        for poly in polys:
            cells = self._cells(poly)
            if cells is None or not cells[1].any():
                return None
            window, mask = cells
            if self.layout.distance[window][mask].min() <= clearance:
                return None
            owners = set(np.unique(self.owner[window][mask]).tolist()) - {_FREE}
            if owners & self.protected:
                return None
            evict |= owners
        return evict

    def _evict(self, ids: set[int]) -> None:
        for i in ids:
            self.owner[self.owner == i] = _FREE
            del self.objects[i]
        self.faces = [f for f in self.faces if f.object_id not in ids]

    def _add(self, obj: WorldObject, faces: list[Face]) -> None:
        self.objects[obj.id] = obj
        self.faces.extend(faces)
        self.protected.add(obj.id)
        self._paint(self._footprint(obj), obj.id)

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _motion(self, source_xy: F64) -> tuple[float, F64]:
        """Draw a rigid motion moving a group at ``source_xy`` to the same spot beside another road part."""
        p_s, t_s = _nearest_frame(self.network, source_xy)
        p_t, t_t = _road_frame(self.rng, self.network)
        if self.rng.random() < 0.5:  # approached from the other direction
            t_t = -t_t
        angle = float(np.arctan2(t_t[1], t_t[0]) - np.arctan2(t_s[1], t_s[0]))
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, -s], [s, c]])
        return angle, p_t - rot @ p_s

    def copy_group(
        self,
        objects: list[WorldObject],
        *,
        min_fraction: float = 1.0,
        anchor: F64 | None = None,
        tries: int = 400,
    ) -> bool:
        """Place one copy of ``objects`` at least ``MIN_SEPARATION_M`` from every placement of them.

        With ``min_fraction < 1`` the members that do not fit are left out, as long as that fraction fits.
        ``anchor`` is the point the copy keeps beside the road (the group's centroid by default).
        """
        centroid = np.mean([o.center for o in objects], axis=0) if anchor is None else np.asarray(anchor)
        taken = [centroid] + [r.apply(centroid) for r in self.replicas if r.sources == _ids(objects)]
        for _ in range(tries):
            angle, shift = self._motion(centroid)
            replica = Replica(_ids(objects), (), angle, shift)
            if min(float(np.linalg.norm(replica.apply(centroid) - p)) for p in taken) < MIN_SEPARATION_M:
                continue
            moved = [
                replace(o, id=-1, center=replica.apply(o.center), yaw=o.yaw + angle, motif=-1)
                for o in objects
            ]
            placed = self._place(moved, min_fraction)
            if placed is None:
                continue
            copies = []
            for k in placed:
                copy = replace(moved[k], id=self._new_id())
                faces = [self._moved_face(f, replica, copy.id) for f in self._faces_of(objects[k].id)]
                self._add(copy, faces)
                copies.append(copy.id)
            self.protected |= set(replica.sources)
            self.replicas.append(
                replace(replica, sources=tuple(objects[k].id for k in placed), copies=tuple(copies))
            )
            return True
        return False

    def _place(self, objects: list[WorldObject], min_fraction: float) -> list[int] | None:
        """Evict what the footprints of ``objects`` cover; return the indices that fit, or None if too few."""
        fits: list[int] = []
        evict: set[int] = set()
        for k, obj in enumerate(objects):
            covered = self._evictions([self._footprint(obj)], clearance=3.0)
            if covered is not None:
                fits.append(k)
                evict |= covered
        if not fits or len(fits) < min_fraction * len(objects):
            return None
        self._evict(evict)
        return fits

    def _faces_of(self, object_id: int) -> list[Face]:
        return [f for f in self.faces if f.object_id == object_id]

    @staticmethod
    def _moved_face(face: Face, replica: Replica, object_id: int) -> Face:
        corners = face.corners.copy()
        corners[:, :2] = replica.apply(face.corners[:, :2])
        return replace(face, corners=corners, object_id=object_id)

    def weak_stretch(self, length_m: float, tries: int = 400) -> bool:
        """Line a road piece with identical weak-texture panels on both sides; place its twin elsewhere."""
        family = str(self.rng.choice(_WEAK_FAMILIES))
        seed = int(self.rng.integers(2**31))
        panel_w, panel_h = 3.0, float(self.rng.uniform(3.5, 4.5))  # tall: they hide the background
        offset = float(self.rng.uniform(4.2, 5.2))
        n = max(1, int(length_m / panel_w))
        for _ in range(tries):
            panels = [
                WorldObject(-1, "wall", family, c, yaw, (panel_w - 0.05, 0.0, panel_h))
                for c, yaw in self._along_road(n, panel_w, offset)
            ]
            placed = self._place(panels, _WEAK_FRACTION) if panels else None
            if placed is None:
                continue
            group = []
            for k in placed:
                obj = replace(panels[k], id=self._new_id())
                size = (panel_w, panel_h)
                self._add(obj, [wall_face(obj.center, obj.yaw, size, family, seed, object_id=obj.id)])
                group.append(obj)
            middle = np.mean([o.center for o in group], axis=0)
            radius = 0.5 * n * panel_w + offset
            x, y = (float(v) for v in middle)
            self.patches.append(GroundPatch((x, y), radius, 0.0, (0.0, 0.0), fill=_GRAVEL))
            if not self.copy_group(group, min_fraction=_WEAK_FRACTION):
                return False
            self._copy_ground(middle, radius)
            return True
        return False

    def _along_road(self, n: int, spacing: float, offset: float) -> list[tuple[F64, float]]:
        """Return ``(centre, yaw)`` of ``n`` panels per side following a random piece of centreline."""
        lengths = np.array([len(p) for p in self.network], np.float64)
        poly = self.network[int(self.rng.choice(len(self.network), p=lengths / lengths.sum()))]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
        span = n * spacing
        if arc[-1] <= span + 2.0:
            return []
        start = float(self.rng.uniform(1.0, arc[-1] - span - 1.0))
        out = []
        for s_m in start + spacing * (np.arange(n) + 0.5):
            i = int(np.clip(np.searchsorted(arc, s_m), 1, len(poly) - 1))
            t = poly[i] - poly[i - 1]
            t = t / (np.linalg.norm(t) + 1e-9)
            p = poly[i - 1] + t * (s_m - arc[i - 1])
            normal = np.array([-t[1], t[0]])
            yaw = float(np.arctan2(t[1], t[0]))
            out += [(p + normal * offset, yaw), (p - normal * offset, yaw + np.pi)]
        return out

    def district(self, radius: float, tries: int = 40) -> bool:
        """Copy every object within ``radius`` of a road point, and the ground under them, elsewhere."""
        for _ in range(tries):
            center, _ = _road_frame(self.rng, self.network)
            members = [o for o in self.objects.values() if np.linalg.norm(o.center - center) < radius]
            if len(members) < 2 or not self.copy_group(members, min_fraction=0.7, anchor=center):
                continue
            self._copy_ground(center, radius)
            return True
        return False

    def _copy_ground(self, center: F64, radius: float) -> None:
        """Copy the ground disc around ``center`` along with the last replica."""
        replica = self.replicas[-1]
        x, y = (float(v) for v in replica.apply(center))
        tx, ty = (float(v) for v in replica.translation)
        self.patches.append(GroundPatch((x, y), radius, replica.rotation, (tx, ty)))

    def world_with_copies(self) -> World:
        """Return the world with every copy added (objects in id order)."""
        ground = replace(self.world.ground, patches=self.world.ground.patches + tuple(self.patches))
        objects = [self.objects[i] for i in sorted(self.objects)]
        return replace(self.world, faces=self.faces, objects=objects, ground=ground)


def _ids(objects: list[WorldObject]) -> tuple[int, ...]:
    return tuple(o.id for o in objects)


def _groups(world: World, network: tuple[F64, ...]) -> tuple[list[list[WorldObject]], list[WorldObject]]:
    """Return the first placement of every motif and the single objects near the road."""
    motifs: dict[int, list[WorldObject]] = {}
    for obj in world.objects:
        if obj.motif >= 0:
            members = motifs.setdefault(obj.motif, [])
            if not members or np.linalg.norm(obj.center - members[0].center) < MIN_SEPARATION_M:
                members.append(obj)
    singles = [
        o
        for o in world.objects
        if o.motif < 0
        and o.kind in _COPY_KINDS
        and float(np.linalg.norm(_nearest_frame(network, o.center)[0] - o.center)) < _NEAR_ROAD_M
    ]
    return list(motifs.values()), singles


def add_replicas(
    world: World, network: tuple[F64, ...], level: str | AliasingLevel, seed: np.random.SeedSequence | int
) -> tuple[World, list[Replica]]:
    """Return ``world`` with the copies of aliasing ``level`` added, and the copies made.

    Raises:
        ValueError: if ``level`` names no aliasing level.
    """
    if isinstance(level, str):
        if level not in ALIASING_LEVELS:
            raise ValueError(f"unknown aliasing level {level!r}: choose one of {', '.join(ALIASING_LEVELS)}")
        level = ALIASING_LEVELS[level]
    if level == AliasingLevel():
        return world, []
    copier = _Copier(world, network, np.random.default_rng(seed))
    motifs, singles = _groups(world, network)
    for group in motifs:
        for _ in range(level.motif_copies):
            copier.copy_group(group)
    order = copier.rng.permutation(len(singles))
    copied = 0
    for i in order:
        single = singles[int(i)]
        if copied < level.object_copies and single.id in copier.objects:  # not evicted by an earlier copy
            copied += copier.copy_group([single])
    for _ in range(level.weak_stretches):
        copier.weak_stretch(level.stretch_m)
    for _ in range(level.districts):
        copier.district(level.district_m)
    return copier.world_with_copies(), copier.replicas
