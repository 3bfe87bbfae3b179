"""Ray casting with Embree (embreex, trimesh's ray backend) and filtered texture lookup.

Each pixel is sampled on an ``s x s`` grid (box filter) and every sample looks its texture up trilinearly at the
level of detail of its footprint, so that neither geometric edges nor fine, distant texture alias. Depth and class
come from the ray through the pixel centre (COLMAP convention: pixel (row i, col j) has its centre at
``(j + 0.5, i + 0.5)``); depth is z-depth in metres, ``inf`` where the ray meets the sky.

The rays are ``camera.cam_from_img`` of the sample positions, so a camera with distortion renders truly distorted
images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from pixviz.data.geometry import Pose
from pixviz.synth.world import AMBIENT, DIFFUSE, SKY, SUN, FrameParams, Geometry, World

CLOUD_HEIGHT = 1000.0  # metres above the camera: the cloud layer
_HORIZON = np.array([208.0, 221.0, 233.0], np.float32)
_ZENITH = np.array([92.0, 142.0, 212.0], np.float32)
_CLOUD = np.array([243.0, 243.0, 246.0], np.float32)


@dataclass
class _FaceData:
    """Per-face arrays the shader needs."""

    vertices: np.ndarray  # (3F, 3) float32
    uv_affine: np.ndarray  # (F, 6) float32: uv0, uv1 - uv0, uv2 - uv0 (texture coords from barycentrics)
    mat: np.ndarray
    cls: np.ndarray
    colour: np.ndarray  # (F, 3) float32, tint x shading
    normal: np.ndarray  # (F, 3) float64, unit
    anchor: np.ndarray  # (F,) float64, n . v0 (the face's plane offset)
    density: np.ndarray  # (F,) float64, texels per metre
    key: np.ndarray  # (F,) int64: faces with one key form one smooth surface (no edge between them)

    @staticmethod
    def of(g: Geometry) -> _FaceData:
        e1, e2 = g.tris[:, 1] - g.tris[:, 0], g.tris[:, 2] - g.tris[:, 0]
        n = np.cross(e1, e2)
        area = np.linalg.norm(n, axis=1)
        n = n / np.maximum(area, 1e-12)[:, None]
        t1, t2 = g.uv[:, 1] - g.uv[:, 0], g.uv[:, 2] - g.uv[:, 0]
        area_uv = np.abs(t1[:, 0] * t2[:, 1] - t1[:, 1] * t2[:, 0])
        shade = AMBIENT + DIFFUSE * np.maximum(0.0, n @ SUN)
        return _FaceData(
            vertices=g.tris.reshape(-1, 3).astype(np.float32),
            uv_affine=np.concatenate([g.uv[:, 0], t1, t2], axis=1).astype(np.float32),
            mat=g.mat,
            cls=g.cls,
            colour=(g.tint * shade[:, None]).astype(np.float32),
            normal=n,
            anchor=np.einsum("ij,ij->i", n, g.tris[:, 0]),
            density=np.sqrt(area_uv / np.maximum(area, 1e-12)),
            key=g.part.astype(np.int64),
        )

    @staticmethod
    def concat(a: _FaceData, b: _FaceData) -> _FaceData:
        fields = ("vertices", "uv_affine", "mat", "cls", "colour", "normal", "anchor", "density")
        return _FaceData(*(np.concatenate([getattr(a, k), getattr(b, k)]) for k in fields),
                         key=np.concatenate([a.key, b.key + (a.key.max() + 1 if len(a.key) else 0)]))


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, inf for sky
    semantics: np.ndarray  # (H, W) uint8


class Renderer:
    """Renders the world through one camera model.

    One ray per pixel centre gives depth, class and a first colour (textures filtered to the pixel's footprint);
    pixels on a geometric edge (a neighbour sees another surface) are then re-rendered with ``supersample`` x
    ``supersample`` rays and box-filtered.
    """

    def __init__(self, world: World, camera: pycolmap.Camera, supersample: int) -> None:
        self.world = world
        self.camera = camera
        self.s = s = max(1, int(supersample))
        W, H = camera.width, camera.height
        self.focal = float(camera.mean_focal_length())
        cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        self.dirs = self._rays(np.stack([cols.ravel(), rows.ravel()], axis=1))
        self.dir_len = np.linalg.norm(self.dirs, axis=1).astype(np.float32)
        # Sub-pixel rays, grouped per pixel: pixel p's rays are rows p * s^2 .. (p + 1) * s^2 - 1.
        off = (np.arange(s) + 0.5) / s
        oy, ox = np.meshgrid(off, off, indexing="ij")
        sub = np.stack([ox.ravel(), oy.ravel()], axis=1)  # (s^2, 2)
        base = np.stack([cols.ravel(), rows.ravel()], axis=1) - 0.5  # pixel corners
        self.sub_dirs = self._rays((base[:, None, :] + sub[None]).reshape(-1, 2)).reshape(H * W, s * s, 3)
        self.sub_len = np.linalg.norm(self.sub_dirs, axis=2).astype(np.float32)
        self.static = _FaceData.of(world.static)
        self._origins: np.ndarray | None = None

    def _rays(self, uv: np.ndarray) -> np.ndarray:
        """Camera-frame ray directions (x, y, 1) of pixel positions: the ray parameter is the z-depth."""
        xy = np.asarray(self.camera.cam_from_img(np.ascontiguousarray(uv, dtype=np.float64)), dtype=np.float64)
        return np.concatenate([xy, np.ones((len(xy), 1))], axis=1).astype(np.float32)

    def _cast(self, scene, origin: np.ndarray, dirs_world: np.ndarray) -> dict:
        n = len(dirs_world)
        if self._origins is None or len(self._origins) < n:
            self._origins = np.empty((n, 3), np.float32)
        o = self._origins[:n]
        o[:] = origin.astype(np.float32)
        return scene.run(o, np.ascontiguousarray(dirs_world), output=1)

    def render(self, pose: Pose, frame_geometry: Geometry, params: FrameParams, rng: np.random.Generator) -> Frame:
        W, H, s = self.camera.width, self.camera.height, self.s
        faces = _FaceData.concat(self.static, _FaceData.of(frame_geometry)) if len(frame_geometry) else self.static
        scene = rtcore_scene.EmbreeScene()
        F = len(faces.mat)
        TriangleMesh(scene=scene, vertices=faces.vertices, indices=np.arange(3 * F, dtype=np.int32).reshape(F, 3))
        C = pose.center
        R32 = pose.R.astype(np.float32)
        dirs = self.dirs @ R32  # world directions (rows of R^T d)
        hit = self._cast(scene, C, dirs)
        prim = hit["primID"]
        colour = self._shade(faces, hit, dirs, self.dir_len, C, params, 1)

        ok = prim >= 0
        depth = np.where(ok, hit["tfar"], np.inf).astype(np.float32).reshape(H, W)
        sem = np.where(ok, faces.cls[np.maximum(prim, 0)], SKY).astype(np.uint8).reshape(H, W)

        if s > 1:
            key = np.where(ok, faces.key[np.maximum(prim, 0)], -1).reshape(H, W)
            edge = np.zeros((H, W), bool)
            dv = key[1:] != key[:-1]
            dh = key[:, 1:] != key[:, :-1]
            edge[1:] |= dv
            edge[:-1] |= dv
            edge[:, 1:] |= dh
            edge[:, :-1] |= dh
            e_idx = np.flatnonzero(edge)
            if len(e_idx):
                sub_dirs = self.sub_dirs[e_idx].reshape(-1, 3) @ R32
                sub_hit = self._cast(scene, C, sub_dirs)
                sub_col = self._shade(faces, sub_hit, sub_dirs, self.sub_len[e_idx].ravel(), C, params, s)
                colour[e_idx] = sub_col.reshape(len(e_idx), s * s, 3).mean(axis=1)

        img = colour.reshape(H, W, 3) * np.float32(params.gain)
        if self.world.conf.noise > 0:
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(self.world.conf.noise)
        rgb = np.clip(np.round(img), 0, 255).astype(np.uint8)
        return Frame(rgb, depth, sem)

    def _shade(self, faces: _FaceData, hit: dict, dirs: np.ndarray, dir_len: np.ndarray, C: np.ndarray,
               params: FrameParams, spp: int) -> np.ndarray:
        """Colour of each ray (textures at the footprint of 1/spp pixel, shading, sky)."""
        prim = hit["primID"]
        out = np.empty((len(prim), 3), np.float32)
        hi = np.flatnonzero(prim >= 0)
        tri = prim[hi]
        bu = hit["u"][hi][:, None]
        bv = hit["v"][hi][:, None]
        A = np.take(faces.uv_affine, tri, axis=0)
        uv = A[:, 0:2] + bu * A[:, 2:4] + bv * A[:, 4:6]
        # Footprint of a sample on the surface: t |d| / (f spp cos), with cos = |n.(X - C)| / (t |d|) and the
        # camera's distance to the face's plane |n.C - n.v0| a per-face constant.
        h = np.abs(faces.anchor - faces.normal @ C).astype(np.float32)
        tdl = hit["tfar"][hi] * dir_len[hi]
        cos = np.maximum(np.take(h, tri) / np.maximum(tdl, 1e-6), 0.05)
        k = np.take(faces.density.astype(np.float32), tri) / np.float32(self.focal * spp)
        lod = np.log2(np.maximum(tdl * k / cos, 1e-6))
        mats = np.take(faces.mat, tri)
        col = np.empty((len(hi), 3), np.float32)
        for m in np.flatnonzero(np.bincount(mats, minlength=len(self.world.textures))):
            idx = np.flatnonzero(mats == m)
            col[idx] = self.world.textures[m].sample(uv[idx, 0], uv[idx, 1], lod[idx])
        col *= np.take(faces.colour, tri, axis=0)
        out[hi] = col
        miss = np.flatnonzero(prim < 0)
        if len(miss):
            out[miss] = self._sky(dirs[miss] / dir_len[miss, None], params, spp)
        return out

    def _sky(self, d: np.ndarray, params: FrameParams, spp: int) -> np.ndarray:
        """Sky colour of unit directions: a gradient and a cloud layer that moves and thins per image."""
        dz = d[:, 2]
        t = np.sqrt(np.clip(dz, 0.0, 1.0))[:, None].astype(np.float32)
        col = _HORIZON + (_ZENITH - _HORIZON) * t
        up = np.flatnonzero(dz > 0.015)
        if len(up):
            z = dz[up]
            xy = d[up, :2] / z[:, None] * CLOUD_HEIGHT + params.cloud_offset
            tex = self.world.textures[self.world.mat("clouds")]
            m = self.world.cloud_m_per_texel
            lod = np.log2(np.maximum(CLOUD_HEIGHT / (z * z * self.focal * spp * m), 1e-6))
            dens = tex.sample(xy[:, 0] / m, xy[:, 1] / m, lod)[:, 0] / 255.0
            cov = params.cloud_coverage
            a = np.clip((dens - cov) / 0.3, 0, 1)
            a = a * a * (3 - 2 * a) * np.clip((z - 0.015) / 0.12, 0, 1)
            cloud = _CLOUD * (0.82 + 0.18 * dens)[:, None]
            col[up] = col[up] + (cloud - col[up]) * a[:, None].astype(np.float32)
        return col
