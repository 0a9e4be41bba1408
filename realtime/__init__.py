"""Realtime renderers of shell spot noise (moderngl, OpenGL 4.3; headless through EGL).

``Renderer`` (renderer.py) holds one scene's kernels on the GPU and renders them with any of
``METHODS``; ``gpu_impulses`` generates a ShellNoise's impulses with compute shaders; ``cli`` and
``bench`` are the ``shellnoise realtime`` and ``shellnoise bench realtime`` subcommands.
See docs/REALTIME.md.
"""
from .renderer import METHODS, Renderer

__all__ = ["METHODS", "Renderer"]
