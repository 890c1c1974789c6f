"""Rendering the simulated room: colour, metric depth and ground-truth instance ids.

Two renderers draw the same world-frame triangles of :class:`sim.world.World`:

- :class:`PybulletRenderer`: pybullet's CPU TinyRenderer, one ``getCameraImage`` call giving lit
  RGB, the depth buffer (linearised with the near/far planes) and the segmentation buffer (body
  ids, mapped to instance ids). The realistic-colour choice.
- :class:`RaycastRenderer`: Open3D's ``RaycastingScene`` (Embree) casting one ray per pixel
  centre, several times faster on CPU. Rays have unit z in the camera frame, so the hit
  parameter is depth along the optical axis, not ray length; geometry ids map to instance ids;
  colour, when asked for, is the category colour shaded by the hit normal (a flat-shaded
  stand-in for RGB). The training-data and fast-demo choice.

Both return noiseless depth in metres, 0 where no surface is hit; noise is :mod:`sim.noise`'s job.
The raycaster also answers how many pixels each object would cover without occluders, which the
segmentation error model needs for its visible-fraction rule (:mod:`sim.segmentation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import pybullet
import trimesh

from common.geometry import transform_points
from sim.camera import CameraConfig, linearise_depth_buffer, opengl_projection, opengl_view, pixel_rays
from sim.world import FLOOR_COLOR, WALL_COLOR, World

BACKGROUND_COLOR = (0.0, 0.0, 0.0)
"""Colour of pixels that see nothing (above the walls), linear RGB."""
TINY_RENDERER_PIXEL_OFFSETS = (0.0, 1.0)
"""Where TinyRenderer samples a pixel (see :func:`sim.camera.opengl_projection`): at integer
screen coordinates, image rows flipped; measured against the raycaster (pixel centres), with which
it then agrees to micrometres on oblique planes instead of being half a pixel off."""


@dataclass
class RenderedView:
    """One noiseless view of the world."""

    depth_m: np.ndarray
    """(H, W) float32, depth along the optical axis in metres; 0 where nothing is hit."""
    instance_ids: np.ndarray
    """(H, W) int32, the instance id of the object each pixel sees; 0 = floor, walls, nothing."""
    color: np.ndarray | None = None
    """(H, W, 3) uint8 RGB, or None when not rendered."""


@dataclass(frozen=True)
class LightConfig:
    """Lighting of both renderers' colour."""

    direction: tuple[float, float, float] = (0.4, 0.25, 1.0)
    """World direction toward the light (normalised on use)."""
    ambient: float = 0.55
    """Ambient coefficient."""
    diffuse: float = 0.45
    """Diffuse coefficient (Lambert)."""


def _check_pose(T_world_cam: np.ndarray) -> np.ndarray:
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    if T_world_cam.shape != (4, 4):
        raise ValueError(f"T_world_cam: expected (4, 4), got {T_world_cam.shape}")
    return T_world_cam


def to_uint8(color: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] -> uint8."""
    return np.clip(np.rint(color * 255.0), 0, 255).astype(np.uint8)


class PybulletRenderer:
    """TinyRenderer colour + depth + segmentation of a :class:`World`."""

    def __init__(self, world: World, camera: CameraConfig, light: LightConfig | None = None) -> None:
        self.world = world
        self.camera = camera
        self.light = light or LightConfig()
        self._projection = opengl_projection(camera, *TINY_RENDERER_PIXEL_OFFSETS).T.flatten().tolist()

    def render(self, T_world_cam: np.ndarray) -> RenderedView:
        """Colour, depth and instance ids seen from ``T_world_cam`` (OpenCV camera pose)."""
        view = opengl_view(_check_pose(T_world_cam)).T.flatten().tolist()
        cam = self.camera
        _, _, rgba, depth_buffer, segmentation = pybullet.getCameraImage(
            cam.width, cam.height, viewMatrix=view, projectionMatrix=self._projection,
            renderer=pybullet.ER_TINY_RENDERER, shadow=0, lightDirection=list(self.light.direction),
            lightAmbientCoeff=self.light.ambient, lightDiffuseCoeff=self.light.diffuse,
            lightSpecularCoeff=0.0, physicsClientId=self.world.client)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
        segmentation = np.asarray(segmentation, dtype=np.int64).reshape(cam.height, cam.width)
        drawn = segmentation >= 0
        depth = np.where(drawn, linearise_depth_buffer(
            np.asarray(depth_buffer).reshape(cam.height, cam.width), cam), 0.0)
        color = np.where(drawn[..., None], rgba[..., :3], to_uint8(np.array(BACKGROUND_COLOR)))
        return RenderedView(depth_m=depth.astype(np.float32),
                            instance_ids=self.world.body_instance[segmentation + 1],
                            color=color.astype(np.uint8))


class RaycastRenderer:
    """Open3D raycasting of a :class:`World`: depth, instance ids, optional shaded colour."""

    def __init__(self, world: World, camera: CameraConfig, light: LightConfig | None = None) -> None:
        self.world = world
        self.camera = camera
        self.light = light or LightConfig()
        self._scene = o3d.t.geometry.RaycastingScene()
        instances, colors = [], []
        for mesh, instance_id, color in [(world.floor, 0, FLOOR_COLOR), (world.walls, 0, WALL_COLOR),
                                         *[(o.mesh, o.instance_id, o.color) for o in world.objects]]:
            geometry_id = self._scene.add_triangles(*_tensors(mesh))
            if geometry_id != len(instances):
                raise RuntimeError(f"RaycastingScene gave geometry id {geometry_id}, expected {len(instances)}")
            instances.append(instance_id)
            colors.append(color)
        self._object_scenes = []
        for obj in world.objects:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(*_tensors(obj.mesh))
            self._object_scenes.append(scene)
        self._geometry_instance = np.array(instances + [0], dtype=np.int32)
        """Instance id per geometry id; the extra last entry serves misses (INVALID_ID is mapped there)."""
        self._geometry_color = np.array(colors + [BACKGROUND_COLOR], dtype=np.float32)
        self._inverse_ray_length = (1.0 / np.linalg.norm(pixel_rays(camera), axis=-1)).ravel().astype(np.float32)
        self._sun = (np.asarray(self.light.direction) / np.linalg.norm(self.light.direction)).astype(np.float32)
        self._object_bounds = np.array([obj.mesh.bounds for obj in world.objects]).reshape(-1, 2, 3)

    def _image_rays(self, T_world_cam: np.ndarray, window: tuple[int, int, int, int] | None = None) -> o3d.core.Tensor:
        """Rays (h, w, 6) float32 through the pixel centres of the image, or of its ``window``
        (u0, v0, u1, v1: columns u0..u1 - 1, rows v0..v1 - 1); directions have unit camera z.

        Open3D's pinhole rays pass through pixel (u + 0.5, v + 0.5) of the K they are given, so
        the principal point is moved by half a pixel to put them through OpenCV pixel centres.
        """
        u0, v0, u1, v1 = window or (0, 0, self.camera.width, self.camera.height)
        K = self.camera.K + np.array([[0.0, 0.0, 0.5 - u0], [0.0, 0.0, 0.5 - v0], [0.0, 0.0, 0.0]])
        return o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(T_world_cam)), u1 - u0, v1 - v0)

    def render(self, T_world_cam: np.ndarray, with_color: bool = True) -> RenderedView:
        """Depth, instance ids and (when ``with_color``) normal-shaded category colour."""
        T_world_cam = _check_pose(T_world_cam)
        cam = self.camera
        rays = self._image_rays(T_world_cam)
        hits = self._scene.cast_rays(rays)
        t_hit = hits["t_hit"].numpy().ravel()
        hit = np.isfinite(t_hit) & (t_hit >= cam.near_m) & (t_hit <= cam.far_m)
        geometry = np.where(hit, hits["geometry_ids"].numpy().ravel(), len(self._geometry_instance) - 1)
        depth = np.where(hit, t_hit, 0.0).astype(np.float32).reshape(cam.height, cam.width)
        ids = self._geometry_instance[geometry].reshape(cam.height, cam.width)
        color = None
        if with_color:
            color = self._shade(hits["primitive_normals"].numpy().reshape(-1, 3),
                                rays.numpy().reshape(-1, 6)[:, 3:], hit, geometry)
        return RenderedView(depth_m=depth, instance_ids=ids, color=color)

    def _shade(self, normals: np.ndarray, directions: np.ndarray, hit: np.ndarray,
               geometry: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8: each hit's geometry colour, lit half by a headlight, half by the sun.

        Written as element-wise products rather than matrix products: a BLAS call per frame
        competes with Embree's threads for the cores and was several times slower here.
        """
        sun = self._sun
        facing_sun = np.abs(normals[:, 0] * sun[0] + normals[:, 1] * sun[1] + normals[:, 2] * sun[2])
        facing_camera = np.abs(normals[:, 0] * directions[:, 0] + normals[:, 1] * directions[:, 1]
                               + normals[:, 2] * directions[:, 2]) * self._inverse_ray_length
        shade = np.where(hit, self.light.ambient + self.light.diffuse * 0.5 * (facing_sun + facing_camera), 1.0)
        color = self._geometry_color[geometry] * shade[:, None].astype(np.float32)
        return to_uint8(color).reshape(self.camera.height, self.camera.width, 3)

    def unoccluded_pixel_counts(self, T_world_cam: np.ndarray, instance_ids: np.ndarray) -> np.ndarray:
        """Pixels each listed object would cover if it were alone in the room, (len(instance_ids),).

        Each object has its own raycasting scene; its rays are cast only through the image
        rectangle bounding its projected world box, and a pixel counts when its ray meets the
        object within the clipping range, whatever lies in front of it.
        """
        T_world_cam = _check_pose(T_world_cam)
        instance_ids = np.asarray(instance_ids, dtype=np.int64)
        if instance_ids.size and (instance_ids.min() < 1 or instance_ids.max() > len(self.world.objects)):
            raise ValueError(f"instance_ids: expected values in 1..{len(self.world.objects)}, "
                             f"got {instance_ids.tolist()}")
        counts = np.zeros(len(instance_ids), dtype=np.int64)
        for index, instance_id in enumerate(instance_ids):
            window = self._window_covering(T_world_cam, self._object_bounds[instance_id - 1])
            if window[2] > window[0] and window[3] > window[1]:
                rays = self._image_rays(T_world_cam, window)
                t_hit = self._object_scenes[instance_id - 1].cast_rays(rays)["t_hit"].numpy()
                counts[index] = np.count_nonzero((t_hit >= self.camera.near_m) & (t_hit <= self.camera.far_m))
        return counts

    def _window_covering(self, T_world_cam: np.ndarray, bounds: np.ndarray) -> tuple[int, int, int, int]:
        """Image window (u0, v0, u1, v1) holding the projection of the world box ``bounds`` (2, 3)."""
        cam = self.camera
        corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(-1, 3)
        points_cam = transform_points(np.linalg.inv(T_world_cam), bounds[corners, [0, 1, 2]])
        if np.any(points_cam[:, 2] < cam.near_m):
            return 0, 0, cam.width, cam.height
        u = cam.fx * points_cam[:, 0] / points_cam[:, 2] + cam.cx
        v = cam.fy * points_cam[:, 1] / points_cam[:, 2] + cam.cy
        u0, u1 = np.clip([np.floor(u.min()), np.ceil(u.max()) + 1], 0, cam.width).astype(int)
        v0, v1 = np.clip([np.floor(v.min()), np.ceil(v.max()) + 1], 0, cam.height).astype(int)
        return int(u0), int(v0), int(u1), int(v1)


def _tensors(mesh: trimesh.Trimesh) -> tuple[o3d.core.Tensor, o3d.core.Tensor]:
    return (o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
