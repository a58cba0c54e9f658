"""The `gaussians` synthesis backend: 3-D Gaussian splatting (Kerbl et al., SIGGRAPH 2023).

Owns: the Gaussians and their SH colour (`model`), the plain-PyTorch rasteriser — EWA
projection, tile binning, depth-ordered alpha compositing (`raster`, the reference) — its
compiled CPU twin (`native`, C++ in `csrc/`) and its gsplat/CUDA twin (`gsplat_path`), the L1 + D-SSIM loss (`losses`), adaptive density control (`density`), the
per-image appearance transforms (`appearance`), fitting (`train`), the standard 3DGS ``.ply``
(`plyio`) and the `Renderer` (`renderer`). Does not own: the sparse reconstruction used for
initialisation (`backends.common.sparse`), datasets, metrics.

Importing this package is light: torch, cv2 and pycolmap load inside functions.
"""
from backends.gaussians.config import GaussiansConfig
from backends.gaussians.renderer import GaussiansRenderer

__all__ = ["GaussiansConfig", "GaussiansRenderer"]
