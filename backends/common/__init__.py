"""What several synthesis backends share (DESIGN.md: a backend imports only `ugna` and this
package; `tests/test_layers.py` checks it backend by backend): SfM and triangulation
(`sparse`) and the store's sparse points, view resizing and neighbours (`views`), PLY I/O
(`plyio`), the torch runtime, per-scene seed and CPU identity (`runtime`), and the lighting
model of the embedded world's sessions (`lighting`). Numpy-level helpers only; heavy imports
stay inside functions."""
