"""ugna: uncertainty-guided view synthesis for visual place recognition.

Owns the backend-agnostic core (cameras, data, render interface, VPR, UE, paradigms).
Importing it stays light: no torch-heavy backend, pyrender or OpenGL is imported here.
"""
__version__ = "0.1.0"
