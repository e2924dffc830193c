"""skfem-peel: simultaneous peeling of thin elastic strip networks (Özdemir 2017)
on scikit-fem line meshes embedded in 3-D."""
from .errors import SceneError, SolveError
from .scene import Scene
from .solver import solve

__version__ = "0.1.0"

__all__ = ["Scene", "solve", "SceneError", "SolveError", "MeshLine3D"]


def __getattr__(name):
    # heavy or optional parts load on first use
    if name in ("MeshLine3D", "MappingLine3D"):
        from . import mesh
        return getattr(mesh, name)
    if name in ("build", "io", "scenefile", "sweep"):
        import importlib
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'skfem_peel' has no attribute {name!r}")
