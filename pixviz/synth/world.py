"""The synthetic landmark: meshes (trimesh), materials and semantic classes, in metres, z up.

Four buildings around a paved square (x east, y north, the square's centre at the origin):

- north, the "college": a distinctive ashlar facade with varied windows, a door, posters, an inscription, and a
  clock tower in front of it;
- east, an office block: one window repeated on a regular grid over a plain wall (class ``repetitive-facade``);
- west, shops in brick: signs with names, display windows, posters;
- south, town houses in plaster: varied windows, flower boxes, posters.

Two raised lawns with trees, a large grass field all around, and the sky: a dome at infinity, shaded per ray by
the renderer (a gradient and a cloud layer that moves and thins per image; depth inf). Per image
(:meth:`World.frame_geometry`) the tree crowns sway and get a fresh foliage offset, and pedestrians and cars are
placed at random in front of the camera: they are in the images and depth maps, never in the map.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from pixviz.data.geometry import Pose
from pixviz.synth import textures as tx
from pixviz.synth.config import SynthConfig

# Semantic classes: id -> (name, legend colour).
CLASSES: list[tuple[int, str, tuple[int, int, int]]] = [
    (0, "sky", (135, 190, 235)),
    (1, "facade", (200, 80, 60)),
    (2, "repetitive-facade", (240, 170, 40)),
    (3, "ground", (128, 128, 128)),
    (4, "grass", (90, 170, 60)),
    (5, "tree", (30, 100, 30)),
    (6, "person", (220, 40, 200)),
    (7, "car", (40, 60, 220)),
]
SKY, FACADE, REPETITIVE, GROUND, GRASS, TREE, PERSON, CAR = range(8)
FACADE_CLASSES = ("facade", "repetitive-facade")

SUN = np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82])
AMBIENT, DIFFUSE = 0.58, 0.48

# Where the walkers go (the square, less the lawns) and where occluders may stand.
WALK_BOX = (-21.0, 21.0, -17.0, 13.0)
PAVED_BOX = (-31.0, 31.0, -27.0, 25.0)


@dataclass(frozen=True)
class Building:
    name: str
    x0: float
    x1: float
    y0: float
    y1: float
    height: float
    front: str  # which face looks onto the square: "n", "s", "e", "w"
    style: str
    floors: int


BUILDINGS = [
    Building("college", -24.0, 20.0, 26.0, 40.0, 11.0, "s", "landmark", 3),
    Building("tower", -4.0, 4.0, 23.5, 31.0, 20.0, "s", "tower", 5),
    Building("office", 32.0, 46.0, -20.0, 16.0, 15.0, "w", "office", 5),
    Building("shops", -46.0, -32.0, -18.0, 14.0, 10.0, "e", "shops", 3),
    Building("houses", -20.0, 22.0, -42.0, -28.0, 9.0, "n", "townhouse", 3),
]
LAWNS = [(-19.0, -10.0, -3.0, 6.0), (10.0, 19.0, -10.0, -1.0)]
LAWN_HEIGHT = 0.12
# Trees: (x, y, crown radius, crown centre height).
TREES = [(-15.5, 2.5, 2.6, 5.0), (-12.0, -0.5, 2.1, 4.4), (13.5, -4.0, 2.8, 5.3), (16.5, -7.5, 2.0, 4.2),
         (-27.0, -23.0, 2.4, 4.8), (27.5, 21.5, 2.5, 5.0)]
TRUNK_RADIUS = 0.22


@dataclass
class Geometry:
    """Triangles with their texture coordinates (level-0 texels), material, class and colour tint per face."""

    tris: np.ndarray  # (F, 3, 3) float64
    uv: np.ndarray  # (F, 3, 2) float64
    mat: np.ndarray  # (F,) int32
    cls: np.ndarray  # (F,) uint8
    tint: np.ndarray  # (F, 3) float32
    part: np.ndarray  # (F,) int64: faces of one part form one smooth surface (no visible edge between them)

    @staticmethod
    def concat(parts: list[Geometry]) -> Geometry:
        parts = [p for p in parts if len(p.tris)]
        offsets = np.cumsum([0] + [int(p.part.max()) + 1 for p in parts[:-1]])
        cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in ("tris", "uv", "mat", "cls", "tint")}
        return Geometry(**cat, part=np.concatenate([p.part + o for p, o in zip(parts, offsets)]))

    def __len__(self) -> int:
        return len(self.tris)

    def trimesh(self) -> trimesh.Trimesh:
        """The triangles as one mesh (unmerged vertices), e.g. for distance queries."""
        F = len(self.tris)
        return trimesh.Trimesh(self.tris.reshape(-1, 3), np.arange(3 * F).reshape(F, 3), process=False)


class _Builder:
    def __init__(self) -> None:
        self.tris: list[np.ndarray] = []
        self.uv: list[np.ndarray] = []
        self.mat: list[np.ndarray] = []
        self.cls: list[np.ndarray] = []
        self.tint: list[np.ndarray] = []
        self.part: list[np.ndarray] = []
        self._next_part = 0

    def add(self, tris, uv, mat: int, cls: int, tint=(1.0, 1.0, 1.0), part=None) -> None:
        tris = np.asarray(tris, np.float64).reshape(-1, 3, 3)
        part = np.zeros(len(tris), np.int64) if part is None else np.asarray(part, np.int64)
        self.part.append(part + self._next_part)
        self._next_part += int(part.max()) + 1 if len(part) else 0
        self.tris.append(tris)
        self.uv.append(np.asarray(uv, np.float64).reshape(-1, 3, 2))
        self.mat.append(np.full(len(tris), mat, np.int32))
        self.cls.append(np.full(len(tris), cls, np.uint8))
        self.tint.append(np.tile(np.asarray(tint, np.float32), (len(tris), 1)))

    def quad(self, p, uv, mat: int, cls: int, tint=(1.0, 1.0, 1.0)) -> None:
        """Corners bottom-left, bottom-right, top-right, top-left as seen from the front (normal towards viewer)."""
        p, uv = np.asarray(p, np.float64), np.asarray(uv, np.float64)
        self.add(p[[[0, 1, 2], [0, 2, 3]]], uv[[[0, 1, 2], [0, 2, 3]]], mat, cls, tint)

    def mesh(self, m: trimesh.Trimesh, mat: int, cls: int, ppm: float, tint=(1.0, 1.0, 1.0),
             uv_offset=(0.0, 0.0), smooth: bool = False) -> None:
        """A closed mesh with planar texture projection along each face's dominant normal axis; unless
        ``smooth``, faces of different orientation are different parts (a box's sides)."""
        tris = m.triangles
        axis = np.argmax(np.abs(m.face_normals), axis=1)
        keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # (F, 2) coordinates spanning the projection plane
        uv = np.take_along_axis(tris, np.repeat(keep[:, None, :], 3, axis=1), axis=2) * ppm
        uv[..., 1] *= -1  # image rows grow downwards, z upwards
        part = None if smooth else np.unique(np.round(m.face_normals * 64), axis=0, return_inverse=True)[1].ravel()
        self.add(tris, uv + np.asarray(uv_offset), mat, cls, tint, part)

    def build(self) -> Geometry:
        if not self.tris:
            z = np.zeros
            return Geometry(z((0, 3, 3)), z((0, 3, 2)), z(0, np.int32), z(0, np.uint8), z((0, 3), np.float32),
                            z(0, np.int64))
        return Geometry(np.concatenate(self.tris), np.concatenate(self.uv), np.concatenate(self.mat),
                        np.concatenate(self.cls), np.concatenate(self.tint), np.concatenate(self.part))


def _face_corners(b: Building, face: str) -> tuple[np.ndarray, float]:
    """Bottom corners (left, right as seen from outside) of a building face and its width."""
    x0, x1, y0, y1 = b.x0, b.x1, b.y0, b.y1
    left, right = {
        "s": ((x0, y0), (x1, y0)),
        "n": ((x1, y1), (x0, y1)),
        "e": ((x1, y0), (x1, y1)),
        "w": ((x0, y1), (x0, y0)),
    }[face]
    left, right = np.array(left, float), np.array(right, float)
    return np.stack([left, right]), float(np.linalg.norm(right - left))


# Faces that can be seen from the square (backs and roofs never are).
_VISIBLE_FACES = {"s": ("s", "e", "w"), "n": ("n", "e", "w"), "e": ("e", "n", "s"), "w": ("w", "n", "s")}


@dataclass
class FrameParams:
    """What changes per image besides the occluders: exposure, sky."""

    gain: float
    cloud_offset: np.ndarray
    cloud_coverage: float
    n_people: int
    n_cars: int


@dataclass
class World:
    """Materials and static geometry, built once per configuration; :meth:`frame_geometry` adds what moves."""

    conf: SynthConfig
    textures: list[tx.Texture] = field(default_factory=list)
    material_names: list[str] = field(default_factory=list)
    static: Geometry | None = None

    def __post_init__(self) -> None:
        rng = np.random.default_rng([self.conf.seed, 0])
        self._mat: dict[str, int] = {}
        ppm = self.conf.facade_ppm

        def add_tex(name: str, img: np.ndarray, wrap: bool) -> int:
            self._mat[name] = len(self.textures)
            self.textures.append(tx.Texture(img, wrap=wrap))
            self.material_names.append(name)
            return self._mat[name]

        self.tile_ppm = 256 / 2.4  # pavement: 4 x 4 tiles of 0.6 m in 256 texels
        add_tex("pavement", tx.pavement(rng, 256, 4), True)
        self.grass_ppm = 128.0
        add_tex("grass", tx.grass(rng, 256), True)
        add_tex("curb", (tx.pavement(rng, 64, 1).astype(np.float32) * 0.8).astype(np.uint8), True)
        self.foliage_ppm = 110.0
        add_tex("foliage", tx.foliage(rng, 256), True)
        add_tex("bark", tx.bark(rng, 128), True)
        add_tex("cloth", tx.cloth(rng, 128), True)
        add_tex("smooth", tx.smooth(rng, 64), True)
        self.cloud_m_per_texel = 6.0
        add_tex("clouds", tx.clouds(rng, 512), True)

        b = _Builder()
        for bld in BUILDINGS:
            for face in _VISIBLE_FACES[bld.front]:
                (left, right), width = _face_corners(bld, face)
                front = face == bld.front
                spec = tx.FacadeSpec(width, bld.height, bld.style if front else "side",
                                     bld.floors if front else max(1, int(bld.height / 3.5)))
                face_ppm = ppm if front else ppm * 0.75
                img = tx.facade(rng, spec, face_ppm)
                mat = add_tex(f"{bld.name}-{face}", img, False)
                h, w = img.shape[:2]
                cls = REPETITIVE if (front and bld.style == "office") else FACADE
                p = [[*left, 0.0], [*right, 0.0], [*right, bld.height], [*left, bld.height]]
                b.quad(p, [[0, h], [w, h], [w, 0], [0, 0]], mat, cls)

        # Pavement over the square, a large field around it (a little lower, so the two never fight).
        x0, x1, y0, y1 = PAVED_BOX
        s = self.tile_ppm
        b.quad([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]],
               [[x0 * s, -y0 * s], [x1 * s, -y0 * s], [x1 * s, -y1 * s], [x0 * s, -y1 * s]],
               self._mat["pavement"], GROUND)
        R, g = 600.0, self.grass_ppm
        # The field's texture coordinates are kept small (the far field is a blur at any level of detail).
        b.quad([[-R, -R, -0.03], [R, -R, -0.03], [R, R, -0.03], [-R, R, -0.03]],
               [[-R * g, R * g], [R * g, R * g], [R * g, -R * g], [-R * g, -R * g]], self._mat["grass"], GRASS)
        for lx0, lx1, ly0, ly1 in LAWNS:
            z = LAWN_HEIGHT
            b.quad([[lx0, ly0, z], [lx1, ly0, z], [lx1, ly1, z], [lx0, ly1, z]],
                   [[lx0 * g, -ly0 * g], [lx1 * g, -ly0 * g], [lx1 * g, -ly1 * g], [lx0 * g, -ly1 * g]],
                   self._mat["grass"], GRASS)
            curb = trimesh.creation.box(bounds=[[lx0 - 0.1, ly0 - 0.1, 0.0], [lx1 + 0.1, ly1 + 0.1, z - 1e-3]])
            b.mesh(curb, self._mat["curb"], GROUND, 64 / 0.6)
        for x, y, _r, zc in TREES:
            trunk = trimesh.creation.cylinder(radius=TRUNK_RADIUS, height=zc, sections=10)
            trunk.apply_translation((x, y, zc / 2))
            b.mesh(trunk, self._mat["bark"], TREE, 128 / 1.0)
        self.static = b.build()

        # Crowns: an irregular, fixed shape that sways a little per image.
        self._crowns = []
        for x, y, r, zc in TREES:
            sph = trimesh.creation.icosphere(subdivisions=2)
            v = sph.vertices.copy()
            bumps = 1.0 + 0.18 * np.sin(v @ rng.normal(size=(3, 4)) * 2.5 + rng.uniform(0, 6, 4)).sum(1) / 2
            v = v * bumps[:, None] * np.array([r, r, 0.85 * r])
            self._crowns.append((sph.faces, v, np.array([x, y, zc + 0.4 * r])))

    def mat(self, name: str) -> int:
        return self._mat[name]

    # --- per image ------------------------------------------------------------------------------------------------
    def frame_params(self, index: int) -> FrameParams:
        rng = np.random.default_rng([self.conf.seed, 1, index])
        c = self.conf
        return FrameParams(
            gain=float(rng.uniform(1 - c.exposure, 1 + c.exposure)),
            cloud_offset=rng.uniform(0, 1e4, 2),
            cloud_coverage=float(rng.uniform(0.35, 0.65)),
            n_people=int(rng.integers(0, c.max_people + 1)),
            n_cars=int(rng.integers(0, c.max_cars + 1)),
        )

    def frame_geometry(self, index: int, pose: Pose) -> Geometry:
        """Swaying crowns plus the pedestrians and cars of image ``index`` (placed in front of its camera)."""
        rng = np.random.default_rng([self.conf.seed, 2, index])
        params = self.frame_params(index)
        b = _Builder()
        for faces, v, centre in self._crowns:
            sway = 0.12 * np.sin(v @ rng.normal(size=(3, 3)) * 1.7 + rng.uniform(0, 2 * np.pi, 3)).sum(1, keepdims=True)
            tilt = np.array([*rng.normal(0, 0.15, 2), 0.0]) * (v[:, 2:3] / 3.0 + 0.5)
            m = trimesh.Trimesh(v * (1 + sway / 3) + tilt + centre, faces, process=False)
            b.mesh(m, self._mat["foliage"], TREE, self.foliage_ppm, uv_offset=rng.uniform(0, 256, 2),
                   tint=rng.uniform(0.85, 1.1, 3) * [1, 1.02, 1], smooth=True)
        C = pose.center
        heading = np.arctan2(pose.R[2, 1], pose.R[2, 0])  # optical axis projected on the ground
        taken: list[tuple[float, float, float]] = [(C[0], C[1], 1.5)]
        for kind, n in (("car", params.n_cars), ("person", params.n_people)):
            for _ in range(n):
                for _try in range(20):
                    d = rng.uniform(6.0, 28.0) if kind == "car" else rng.uniform(3.0, 22.0)
                    a = heading + rng.uniform(-0.6, 0.6)
                    x, y = C[0] + d * np.cos(a), C[1] + d * np.sin(a)
                    rad = 2.4 if kind == "car" else 0.5
                    if _placeable(x, y, rad, taken, on_lawn_ok=(kind == "person")):
                        break
                else:
                    continue
                taken.append((x, y, rad))
                yaw = rng.uniform(0, 2 * np.pi)
                if kind == "car":
                    _car(b, self, rng, x, y, yaw)
                else:
                    _person(b, self, rng, x, y, yaw)
        return b.build()


def _placeable(x: float, y: float, rad: float, taken, *, on_lawn_ok: bool) -> bool:
    x0, x1, y0, y1 = PAVED_BOX
    if not (x0 + rad < x < x1 - rad and y0 + rad < y < y1 - rad):
        return False
    for b in BUILDINGS:
        if b.x0 - rad < x < b.x1 + rad and b.y0 - rad < y < b.y1 + rad:
            return False
    if not on_lawn_ok:
        for lx0, lx1, ly0, ly1 in LAWNS:
            if lx0 - rad < x < lx1 + rad and ly0 - rad < y < ly1 + rad:
                return False
    for tx_, ty, *_ in TREES:
        if np.hypot(x - tx_, y - ty) < rad + 0.6:
            return False
    return all(np.hypot(x - ox, y - oy) > rad + orad for ox, oy, orad in taken)


def _placed(m: trimesh.Trimesh, x: float, y: float, yaw: float, z: float = 0.0) -> trimesh.Trimesh:
    T = trimesh.transformations.rotation_matrix(yaw, (0, 0, 1))
    T[:3, 3] = (x, y, z)
    return m.apply_transform(T)


def _box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents).apply_translation(centre)


def _person(b: _Builder, w: World, rng: np.random.Generator, x: float, y: float, yaw: float) -> None:
    s = rng.uniform(0.88, 1.08)
    z = LAWN_HEIGHT if any(l[0] < x < l[1] and l[2] < y < l[3] for l in LAWNS) else 0.0
    shirt, trousers = rng.uniform(20, 235, 3) / 235, rng.uniform(15, 160, 3) / 235
    skin = np.array([0.95, 0.78, 0.65]) * rng.uniform(0.45, 1.05)
    stride = rng.uniform(-0.25, 0.25)
    parts = [
        (_box((0.15 * s, 0.17 * s, 0.86 * s), (stride * s, 0.11 * s, 0.43 * s)), "cloth", trousers),
        (_box((0.15 * s, 0.17 * s, 0.86 * s), (-stride * s, -0.11 * s, 0.43 * s)), "cloth", trousers),
        (_box((0.26 * s, 0.44 * s, 0.62 * s), (0, 0, 1.17 * s)), "cloth", shirt),
        (_box((0.1 * s, 0.1 * s, 0.6 * s), (-stride * 0.6 * s, 0.28 * s, 1.15 * s)), "cloth", shirt),
        (_box((0.1 * s, 0.1 * s, 0.6 * s), (stride * 0.6 * s, -0.28 * s, 1.15 * s)), "cloth", shirt),
        (trimesh.creation.icosphere(1, radius=0.115 * s).apply_translation((0, 0, 1.62 * s)), "smooth", skin, True),
    ]
    for m, mat, tint, *smooth in parts:
        b.mesh(_placed(m, x, y, yaw, z), w.mat(mat), PERSON, 128 / 0.5, tint=tint, uv_offset=rng.uniform(0, 128, 2),
               smooth=bool(smooth))


def _car(b: _Builder, w: World, rng: np.random.Generator, x: float, y: float, yaw: float) -> None:
    paint = rng.uniform(10, 235, 3) / 235
    glass = np.array([0.18, 0.2, 0.24]) * rng.uniform(0.7, 1.3)
    tyre = np.array([0.1, 0.1, 0.1])
    parts = [
        (_box((4.3, 1.8, 0.72), (0, 0, 0.66)), paint),
        (_box((2.3, 1.6, 0.55), (-0.2, 0, 1.3)), glass),
    ]
    for sx in (-1.35, 1.35):
        for sy in (-0.82, 0.82):
            wheel = trimesh.creation.cylinder(radius=0.33, height=0.22, sections=12)
            wheel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
            parts.append((wheel.apply_translation((sx, sy, 0.33)), tyre))
    for m, tint in parts:
        b.mesh(_placed(m, x, y, yaw), w.mat("smooth"), CAR, 64 / 1.0, tint=tint)
