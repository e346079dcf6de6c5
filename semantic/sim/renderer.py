"""CPU ray-cast rendering of a world (Open3D RaycastingScene): colour, z-depth, instance ids."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from semantic.sim.textures import make_texture
from semantic.sim.world import World
from semantic.types import CameraIntrinsics

_TEX = 256  # texture side, px
_MIP_LEVELS = 4  # pre-filtered levels so distant surfaces do not alias
_LIGHT = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])  # towards the light


@dataclass(frozen=True)
class RenderedView:
    """A noise-free view: what an ideal camera and depth sensor would see."""

    color: np.ndarray  # (H, W, 3) uint8 BGR, shaded
    depth: np.ndarray  # (H, W) float32 z-depth (m), inf where no surface
    instance: np.ndarray  # (H, W) int32: 0 room, k object k, -1 nothing
    albedo: np.ndarray  # (H, W) float32 surface brightness in [0, 1] (dark surfaces lose depth)


class Renderer:
    """Renders one world through one pinhole camera (distortion-free)."""

    def __init__(self, world: World, camera: CameraIntrinsics, n_threads: int = 0) -> None:
        self.world = world
        self.camera = camera
        self.n_threads = n_threads
        self._scene = o3d.t.geometry.RaycastingScene()
        n = len(world.primitives)
        # Index n stands for "no hit"; its entries are never used for colour.
        self._params = np.zeros((n + 1, 8), np.float32)  # see _sample
        self._instance = np.full(n + 1, -1, np.int32)
        geometry_to_primitive: dict[int, int] = {}
        rng = np.random.default_rng(world.spec.seed)
        mips = np.zeros((_MIP_LEVELS, n + 1, _TEX, _TEX, 3), np.uint8)
        for i, prim in enumerate(world.primitives):
            gid = self._scene.add_triangles(_mesh(prim.shape, prim.size, prim.T_world_local))
            geometry_to_primitive[gid] = i
            R = prim.T_world_local[:3, :3]
            if not np.allclose(R[2], [0, 0, 1]):
                raise ValueError("primitives must be placed by yaw only")
            self._params[i] = [
                R[0, 0],
                R[1, 0],
                *prim.T_world_local[:3, 3],
                prim.size[0] / 2.0,
                1.0 / prim.texel,
                prim.shape == "cylinder",
            ]
            self._instance[i] = prim.instance
            mips[:, i] = _mip_stack(make_texture(prim.material, rng, _TEX))
        self._n_textures = n + 1
        self._texels = mips.reshape(-1, 3)  # flat, for one gather per pixel
        self._geometry_to_primitive = np.full(max(geometry_to_primitive) + 2, n, np.int64)
        for gid, i in geometry_to_primitive.items():
            self._geometry_to_primitive[gid] = i
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        self._dirs_camera = (
            np.stack(
                [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)],
                -1,
            )
            .reshape(-1, 3)
            .astype(np.float32)
        )  # z = 1, so the hit distance is the z-depth
        self._dirs_unit = self._dirs_camera / np.linalg.norm(self._dirs_camera, axis=1)[:, None]

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (N,) along ``directions`` (N, 3) (inf: no hit) and the instances hit (N,)."""
        rays = np.hstack([origins, directions]).astype(np.float32)
        hit = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.n_threads)
        prim = self._primitive_of(hit["geometry_ids"].numpy())
        return hit["t_hit"].numpy().astype(np.float64), self._instance[prim]

    def _primitive_of(self, geometry_ids: np.ndarray) -> np.ndarray:
        ids = geometry_ids.astype(np.int64)
        ids[(ids < 0) | (ids >= len(self._geometry_to_primitive))] = -1
        return self._geometry_to_primitive[ids]

    def render(self, T_world_camera: np.ndarray) -> RenderedView:
        cam = self.camera
        R, t = T_world_camera[:3, :3].astype(np.float32), T_world_camera[:3, 3]
        dirs = self._dirs_camera @ R.T
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = t
        rays[:, 3:] = dirs
        hit = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.n_threads)
        depth = hit["t_hit"].numpy()
        prim = self._primitive_of(hit["geometry_ids"].numpy())
        normals = hit["primitive_normals"].numpy()
        # The room encloses the camera, so nearly every ray hits: shade all, then blank misses.
        missed = ~np.isfinite(depth)
        z = np.where(missed, 0.0, depth).astype(np.float32)
        points = dirs * z[:, None]
        points += t.astype(np.float32)
        texel = self._sample(prim, points, normals, z)
        shade = np.abs(normals @ _LIGHT.astype(np.float32))
        shade *= 0.45
        shade += 0.55
        colour = texel * shade[:, None]
        colour[missed] = 0.0
        albedo = texel.mean(axis=1) * np.float32(1.0 / 255.0)
        shape = (cam.height, cam.width)
        return RenderedView(
            color=np.clip(colour, 0, 255).astype(np.uint8).reshape(*shape, 3),
            depth=depth.reshape(shape),
            instance=self._instance[prim].reshape(shape),
            albedo=albedo.reshape(shape),
        )

    def _sample(
        self, prim: np.ndarray, points: np.ndarray, normals: np.ndarray, depth: np.ndarray
    ) -> np.ndarray:
        """(P, 3) float32 texture colour at world ``points`` (P, 3) on primitives ``prim`` (P,).

        Primitives are placed by yaw only, so world-to-local is a rotation about z.
        """
        par = self._params[prim]  # one gather: cos, sin, tx, ty, tz, radius, 1/texel, cylinder
        c, s = par[:, 0], par[:, 1]
        dx = points[:, 0] - par[:, 2]
        dy = points[:, 1] - par[:, 3]
        lx = c * dx + s * dy
        ly = c * dy - s * dx
        lz = points[:, 2] - par[:, 4]
        nx = np.abs(c * normals[:, 0] + s * normals[:, 1])
        ny = np.abs(c * normals[:, 1] - s * normals[:, 0])
        nz = np.abs(normals[:, 2])
        along_x = (nx >= ny) & (nx >= nz)
        along_z = (nz > nx) & (nz >= ny)
        # Planar mapping on the face the normal points along; cylinders unroll their side.
        u = np.where(along_x, ly, lx)
        v = np.where(along_z, ly, lz)
        side = (par[:, 7] > 0) & ~along_z
        if side.any():
            u[side] = np.arctan2(ly[side], lx[side]) * par[side, 5]
        scale = par[:, 6]
        face_offset = np.where(along_x, 97, np.where(along_z, 194, 0))
        iu = (np.floor(u * scale).astype(np.int32) + face_offset) & (_TEX - 1)
        iv = np.floor(v * scale).astype(np.int32) & (_TEX - 1)
        # Mip level from the pixel footprint on the surface, in texels.
        cos = np.abs(np.einsum("pi,pi->p", normals, self._dirs_unit))
        footprint = depth * scale / (self.camera.fx * np.maximum(cos, 0.2))
        level = np.clip(np.log2(np.maximum(footprint, 1.0)), 0, _MIP_LEVELS - 1).astype(np.int32)
        flat = ((level * self._n_textures + prim.astype(np.int32)) * _TEX + iv) * _TEX + iu
        return self._texels[flat].astype(np.float32)


def _mesh(shape: str, size: np.ndarray, T: np.ndarray) -> o3d.t.geometry.TriangleMesh:
    if shape == "box":
        mesh = o3d.geometry.TriangleMesh.create_box(*size)
        mesh.translate(-size / 2.0)
    elif shape == "cylinder":
        mesh = o3d.geometry.TriangleMesh.create_cylinder(size[0] / 2.0, size[2], resolution=32)
    else:
        raise ValueError(f"unknown primitive shape {shape!r}")
    mesh.transform(T)
    return o3d.t.geometry.TriangleMesh.from_legacy(mesh)


def _mip_stack(texture: np.ndarray) -> np.ndarray:
    """(_MIP_LEVELS, S, S, 3): level k is the texture low-passed to 2^k texels per pixel."""
    levels = [texture]
    for k in range(1, _MIP_LEVELS):
        sigma = 0.5 * 2**k
        levels.append(cv2.GaussianBlur(texture, (0, 0), sigma, borderType=cv2.BORDER_WRAP))
    return np.stack(levels)
