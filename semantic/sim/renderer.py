"""CPU ray-cast rendering of a world (Open3D RaycastingScene): colour, z-depth, instance ids."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from semantic.open3d_quiet import o3d
from semantic.sim.textures import make_texture
from semantic.sim.world import World
from semantic.types import CameraIntrinsics

_TEX = 256  # texture side, px
_MIP_LEVELS = 4  # pre-filtered levels so distant surfaces do not alias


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
        self._params = np.zeros((n + 1, 8), np.float32)  # see _shade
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
        light = world.spec.light
        towards = np.array(light.direction) / np.linalg.norm(light.direction)
        # towards the light (3,), ambient, brightness
        self._light = np.r_[towards, light.ambient, light.brightness]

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
        """The view from T_world_camera (4, 4), or, for a rolling shutter, from one pose per
        image row (H, 4, 4)."""
        cam = self.camera
        T_rows = np.broadcast_to(T_world_camera, (cam.height, 4, 4))
        R = np.ascontiguousarray(T_rows[:, :3, :3], dtype=np.float32)
        t = np.ascontiguousarray(T_rows[:, :3, 3], dtype=np.float32)
        n = len(self._dirs_camera)
        rays = np.empty((n, 6), np.float32)
        _make_rays(self._dirs_camera, R, t, cam.width, rays)
        hit = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.n_threads)
        depth = hit["t_hit"].numpy()
        normals = hit["primitive_normals"].numpy()
        colour = np.empty((n, 3), np.uint8)
        albedo = np.empty(n, np.float32)
        instance = np.empty(n, np.int32)
        _shade(
            hit["geometry_ids"].numpy(),
            self._geometry_to_primitive,
            self._instance,
            depth,
            normals,
            rays,
            self._dirs_unit,
            self._params,
            self._texels,
            self._n_textures,
            np.float32(cam.fx),
            self._light,
            colour,
            albedo,
            instance,
        )
        shape = (cam.height, cam.width)
        return RenderedView(
            color=colour.reshape(*shape, 3),
            depth=depth.reshape(shape),
            instance=instance.reshape(shape),
            albedo=albedo.reshape(shape),
        )


@numba.njit(cache=True)
def _make_rays(
    dirs_camera: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, rays: np.ndarray
) -> None:
    """rays (N, 6) = origin t[row] (3,), direction R[row] @ d for each camera direction d
    (N, 3) of a row-major image ``width`` pixels wide; R (H, 3, 3) and t (H, 3) per row."""
    for i in range(len(dirs_camera)):
        row = i // width
        dx, dy, dz = dirs_camera[i, 0], dirs_camera[i, 1], dirs_camera[i, 2]
        rays[i, 0], rays[i, 1], rays[i, 2] = t[row, 0], t[row, 1], t[row, 2]
        for r in range(3):
            rays[i, 3 + r] = R[row, r, 0] * dx + R[row, r, 1] * dy + R[row, r, 2] * dz


@numba.njit(cache=True, fastmath=True)
def _shade(
    geometry_ids: np.ndarray,
    geometry_to_primitive: np.ndarray,
    instance_of: np.ndarray,
    depth: np.ndarray,
    normals: np.ndarray,
    rays: np.ndarray,
    dirs_unit: np.ndarray,
    params: np.ndarray,
    texels: np.ndarray,
    n_textures: int,
    fx: np.float32,
    light: np.ndarray,
    colour: np.ndarray,
    albedo: np.ndarray,
    instance: np.ndarray,
) -> None:
    """Texture lookup and Lambert shading per pixel, into ``colour``, ``albedo``, ``instance``.
    ``light``: the direction towards it (3,), the ambient share and the brightness.

    ``params`` rows: cos, sin (primitives are placed by yaw only), centre x y z, radius,
    1/texel, is-cylinder. Textures: planar mapping on the face the normal points along,
    cylinders unroll their side; the mip level follows the pixel footprint in texels.
    """
    n_geometries = len(geometry_to_primitive)
    for i in range(len(depth)):
        g = geometry_ids[i]
        k = geometry_to_primitive[g] if g < n_geometries else n_textures - 1
        instance[i] = instance_of[k]
        z = depth[i]
        if not np.isfinite(z):
            colour[i, 0] = colour[i, 1] = colour[i, 2] = 0
            albedo[i] = 0.0
            continue
        c, s = params[k, 0], params[k, 1]
        dx = rays[i, 0] + rays[i, 3] * z - params[k, 2]
        dy = rays[i, 1] + rays[i, 4] * z - params[k, 3]
        lz = rays[i, 2] + rays[i, 5] * z - params[k, 4]
        lx = c * dx + s * dy
        ly = c * dy - s * dx
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        nx = abs(c * n0 + s * n1)
        ny = abs(c * n1 - s * n0)
        nz = abs(n2)
        if nx >= ny and nx >= nz:
            u, v, face = ly, lz, 97
        elif nz > nx and nz >= ny:
            u, v, face = lx, ly, 194
        else:
            u, v, face = lx, lz, 0
        if params[k, 7] > 0 and face != 194:
            u = np.arctan2(ly, lx) * params[k, 5]
        scale = params[k, 6]
        iu = (int(np.floor(u * scale)) + face) & (_TEX - 1)
        iv = int(np.floor(v * scale)) & (_TEX - 1)
        cos = abs(n0 * dirs_unit[i, 0] + n1 * dirs_unit[i, 1] + n2 * dirs_unit[i, 2])
        footprint = z * scale / (fx * max(cos, 0.2))
        level = 0
        while footprint >= 2.0 and level < _MIP_LEVELS - 1:
            footprint *= 0.5
            level += 1
        row = ((level * n_textures + k) * _TEX + iv) * _TEX + iu
        lit = abs(n0 * light[0] + n1 * light[1] + n2 * light[2])
        shade = (light[3] + (1.0 - light[3]) * lit) * light[4]
        total = 0.0
        for ch in range(3):
            value = texels[row, ch]
            total += value
            colour[i, ch] = min(255.0, value * shade)
        albedo[i] = total / 765.0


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
