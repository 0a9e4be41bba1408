"""shellnoise: volumetric shell spot noise (Pavie et al. 2016).

Layers, each importing only itself and those below it (docs/ARCHITECTURE.md places every
module; ``tests/test_structure.py`` checks the imports): the foundation (``files``,
``imageio``, ``camera``, ...), the model ``mi_shellnoise.model`` (the specification, numpy
float64), the scene modules (``scene``, ``shot``, ...), the renderers ``mi_shellnoise.mitsuba``
(Mitsuba 3 plugins and the reference renderer) and ``realtime``, the applications
``mi_shellnoise.viewer`` and ``validation``, and the commands (``mi_shellnoise.commands``: the
``shellnoise`` command).

Importing this package (or the model) imports neither Mitsuba nor Dr.Jit. Importing
``mi_shellnoise.mitsuba`` points Dr.Jit at a usable libLLVM and registers the plugins for the
Mitsuba variant set (``llvm_ad_rgb``; ``cuda_ad_rgb`` with a CUDA device), now or by a later
``mi.set_variant``; other variants are refused in one line.
"""
__version__ = "0.1.0"
