"""The `mesh` and `points` synthesis backends (pycolmap + OpenCV + open3d, drawn by pyrender).

Owns: reconstruction from posed training frames — sparse points triangulated by pycolmap with
the known poses (`sparse`), per-view depth between neighbouring views with OpenCV (`depth`,
`dense`), fusion into a vertex-coloured mesh and point cloud with open3d (`fusion`) — and
unlit off-screen drawing through `ugna.gl` (`raster`). Does not own: GL platform set-up
(`ugna.gl`), datasets, metrics.

Importing this package is light: pycolmap, open3d, pyrender and cv2 load inside functions.
"""
from backends.mesh.config import MeshConfig, PointsConfig, ReconstructionConfig
from backends.mesh.renderer import MeshRenderer, PointsRenderer

__all__ = ["MeshConfig", "PointsConfig", "ReconstructionConfig", "MeshRenderer", "PointsRenderer"]
