"""skfem-peel: simultaneous peeling of thin elastic strip networks (Özdemir 2017)
on scikit-fem line meshes embedded in 3-D."""
from .errors import SceneError, SolveError
from .scene import Scene

__version__ = "0.2.0"

__all__ = ["Scene", "solve", "SceneError", "SolveError", "MeshLine3D", "load_scene",
           "load_result", "build", "adhesion", "vtk", "scenefile", "history", "plot", "render",
           "sweep", "forms", "peel", "truss"]


def __getattr__(name):
    # heavy or optional parts load on first use
    if name == "solve":                # scipy.sparse loads on first use
        from .solver import solve
        return solve
    if name in ("MeshLine3D", "MappingLine3D"):
        from . import mesh
        return getattr(mesh, name)
    if name in ("build", "scenefile", "sweep", "vtk", "history", "plot", "render",
                "adhesion", "cli", "forms", "peel", "truss", "model", "result"):
        import importlib
        return importlib.import_module(f".{name}", __name__)
    if name == "load_scene":
        from .scenefile import load_scene
        return load_scene
    if name == "load_result":
        from .resultfile import load_result
        return load_result
    raise AttributeError(f"module 'skfem_peel' has no attribute {name!r}")
