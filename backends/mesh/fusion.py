"""Fusing per-view depth maps into a coloured mesh and point cloud with open3d.

- ``tsdf``: a TSDF voxel-block grid (open3d tensor API); mesh by marching cubes, cloud from it.
- ``poisson``: the depth maps back-projected (normals per view, oriented towards the camera),
  merged on a voxel grid, screened Poisson; vertices of low point density trimmed.

Results are plain numpy arrays (float32 positions, uint8 colours): exactly what is saved, so a
loaded model renders bit-for-bit like the fitted one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backends.mesh.depth import backproject
from ugna.cameras import Camera


@dataclass
class DenseModel:
    """The fused geometry."""

    vertices: np.ndarray  # [V, 3] float32
    faces: np.ndarray  # [F, 3] int32
    vertex_rgb: np.ndarray  # [V, 3] uint8
    points: np.ndarray  # [P, 3] float32
    point_rgb: np.ndarray  # [P, 3] uint8


def empty_model() -> DenseModel:
    """No geometry (every depth map empty): renders show only the background."""
    return DenseModel(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32),
                      np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.float32),
                      np.zeros((0, 3), np.uint8))


def concat_models(models: list[DenseModel]) -> DenseModel:
    """One model holding all of `models` (e.g. one per scene)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in models[:-1]])
    return DenseModel(np.concatenate([m.vertices for m in models]).astype(np.float32),
                      np.concatenate([m.faces + o for m, o in zip(models, offsets)])
                      .astype(np.int32),
                      np.concatenate([m.vertex_rgb for m in models]).astype(np.uint8),
                      np.concatenate([m.points for m in models]).astype(np.float32),
                      np.concatenate([m.point_rgb for m in models]).astype(np.uint8))


def canonical(model: DenseModel) -> DenseModel:
    """The same geometry in a fixed order (vertices, faces, points sorted).

    open3d's voxel-block hash map fills in thread order; sorting makes fits bit-reproducible.
    """
    vkey = np.lexsort(np.column_stack([model.vertex_rgb, model.vertices]).T)
    remap = np.empty_like(vkey)
    remap[vkey] = np.arange(len(vkey))
    faces = remap[model.faces] if len(model.faces) else model.faces
    faces = faces[np.lexsort(faces.T[::-1])] if len(faces) else faces
    pkey = np.lexsort(np.column_stack([model.point_rgb, model.points]).T)
    return DenseModel(model.vertices[vkey], faces.astype(np.int32), model.vertex_rgb[vkey],
                      model.points[pkey], model.point_rgb[pkey])


def _to_uint8(colors) -> np.ndarray:
    return np.clip(np.round(np.asarray(colors) * 255.0), 0, 255).astype(np.uint8)


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (np.asarray(mesh.vertices, np.float32), np.asarray(mesh.triangles, np.int32),
            _to_uint8(mesh.vertex_colors))


def remove_small_components(mesh, min_fraction: float):
    """Drop connected components with fewer than `min_fraction` of all triangles."""
    if min_fraction <= 0 or len(mesh.triangles) == 0:
        return mesh
    labels, counts, _ = mesh.cluster_connected_triangles()
    labels, counts = np.asarray(labels), np.asarray(counts)
    small = counts[labels] < min_fraction * len(labels)
    mesh.remove_triangles_by_mask(small)
    mesh.remove_unreferenced_vertices()
    return mesh


def _tensor_camera(cam: Camera):
    """(intrinsic [3, 3], extrinsic world-to-camera [4, 4]) as open3d float64 tensors."""
    import open3d.core as o3c

    return (o3c.Tensor(np.ascontiguousarray(cam.K), o3c.float64),
            o3c.Tensor(np.ascontiguousarray(cam.w2c), o3c.float64))


def tsdf_volume(views: list[tuple[Camera, np.ndarray, np.ndarray]], voxel: float,
                trunc_voxels: float, block_resolution: int = 8):
    """A TSDF `VoxelBlockGrid` (open3d tensor API) with every (camera, rgb, depth) integrated.

    The legacy ``ScalableTSDFVolume`` of open3d-cpu 0.20 extracts nothing (0 triangles even
    for a flat wall), hence the tensor API.
    """
    import open3d as o3d
    import open3d.core as o3c

    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32), attr_channels=((1), (1), (3)),
        voxel_size=voxel, block_resolution=block_resolution, block_count=4096,
        device=o3c.Device("CPU:0"))
    for cam, rgb, depth in views:
        if not np.any(depth > 0):
            continue
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, np.float32)))
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, np.float32) / 255.0))
        K, E = _tensor_camera(cam)
        dmax = float(depth.max()) * 1.01
        blocks = grid.compute_unique_block_coordinates(d, K, E, 1.0, dmax, trunc_voxels)
        grid.integrate(blocks, d, c, K, K, E, 1.0, dmax, trunc_voxels)
    return grid


def tsdf_fuse(views: list[tuple[Camera, np.ndarray, np.ndarray]], voxel: float,
              trunc_voxels: float, min_weight: float, min_component: float) -> DenseModel:
    """TSDF fusion of (camera, rgb [H, W, 3] uint8, depth [H, W] float32) triples.

    Surfaces seen with less than `min_weight` total weight (about: views) are dropped.
    """
    if not any(np.any(d > 0) for _, _, d in views):
        return empty_model()
    grid = tsdf_volume(views, voxel, trunc_voxels)
    mesh = grid.extract_triangle_mesh(weight_threshold=min_weight).to_legacy()
    mesh = remove_small_components(mesh, min_component)
    cloud = grid.extract_point_cloud(weight_threshold=min_weight).to_legacy()
    return canonical(DenseModel(*_mesh_arrays(mesh), np.asarray(cloud.points, np.float32),
                                _to_uint8(cloud.colors)))


def merged_cloud(views: list[tuple[Camera, np.ndarray, np.ndarray]], voxel: float):
    """All depth maps as one open3d cloud with colours and camera-facing normals, voxel-merged."""
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for cam, rgb, depth in views:
        pts, idx = backproject(cam, depth)
        if len(pts) < 16:
            continue
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        pcd.colors = o3d.utility.Vector3dVector(rgb.reshape(-1, 3)[idx] / 255.0)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel, max_nn=24))
        pcd.orient_normals_towards_camera_location(cam.center)
        merged += pcd
    return merged.voxel_down_sample(voxel)


def trim_far_vertices(mesh, points: np.ndarray, max_dist: float):
    """Remove the vertices of an open3d mesh farther than `max_dist` from every point [N, 3].

    Poisson closes the surface: around an object seen against an empty backdrop it invents
    sheets far from any measured point; this keeps only the surface the depth maps support.
    """
    from scipy.spatial import cKDTree

    if max_dist <= 0 or len(mesh.vertices) == 0 or len(points) == 0:
        return mesh
    dist = cKDTree(points).query(np.asarray(mesh.vertices), workers=1)[0]
    mesh.remove_vertices_by_mask(dist > max_dist)
    return mesh


def poisson_fuse(views: list[tuple[Camera, np.ndarray, np.ndarray]], voxel: float, depth: int,
                 trim: float, min_component: float, max_dist_voxels: float = 0.0) -> DenseModel:
    """Screened Poisson surface of the merged cloud: low-density vertices trimmed, and (when
    `max_dist_voxels` > 0) vertices farther than that many voxels from the cloud."""
    import open3d as o3d

    cloud = merged_cloud(views, voxel)
    if len(cloud.points) < 16:
        return empty_model()
    mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        cloud, depth=depth, n_threads=1)  # multi-threaded Poisson is not bit-reproducible
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, trim))
    box = cloud.get_axis_aligned_bounding_box()
    mesh = mesh.crop(box.scale(1.05, box.get_center()))
    mesh = trim_far_vertices(mesh, np.asarray(cloud.points), max_dist_voxels * voxel)
    mesh = remove_small_components(mesh, min_component)
    return canonical(DenseModel(*_mesh_arrays(mesh), np.asarray(cloud.points, np.float32),
                                _to_uint8(cloud.colors)))
