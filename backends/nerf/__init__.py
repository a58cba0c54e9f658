"""Shared NeRF machinery for the `nerf-o` and `nerf-h` backends.

Owns, one module each (plain functions over tensors, shapes in comments):

==============  ============================================================================
module          what it owns
==============  ============================================================================
config          `NerfConfig`: every knob both backends share (no torch import)
scene           `SceneFrame`: normalisation of one scene from its poses and sparse points
                or depth bounds, with the stated near/far (numpy)
rays            rays from a `Camera` — the one place where OpenCV camera axes meet rays
encoding        positional encoding
sampling        stratified (linear or inverse-depth) and importance (hierarchical) sampling
volume          volume rendering: static (NeRF) and static + transient (NeRF-W) compositing
fields          the NeRF MLP: trunk with skip, density, view-dependent colour, optional
                appearance input and transient head
appearance      DFNet's luminance histogram and its embedding tables
occupancy       an occupancy grid that skips empty space (acceleration that keeps the method)
precision       fp32 or bf16 MLPs: chosen per machine by a short probe of the network,
                for rendering and for training, cached (no torch import)
pipeline        coarse + fine rendering of ray batches (fast path and plain reference path),
                chunked rendering of whole cameras
losses          NeRF's and NeRF-W's losses
train           the training loop: ray batches, schedule, progress bar with running PSNR,
                checkpoints with resume
renderer        `NerfRendererBase`: the `Renderer` both backends are (torch imported lazily)
==============  ============================================================================

Does not own: which recipe a backend is (``backends/nerf_o.py``, ``backends/nerf_h.py``),
datasets, cameras and their conventions (``ugna.cameras``), metrics.

Normalisation of images inside the networks: float32 RGB in [0, 1] (uint8 / 255).
Importing this package imports no torch; the modules that need it import it at their top and
are imported lazily by `renderer`.
"""
