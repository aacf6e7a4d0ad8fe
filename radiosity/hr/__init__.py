"""Hierarchical radiosity (HSA91) with one-sided clustering, error control and final gather.

Numeric engine only: no ``pxr``, no ``usdgonio``. Entry point :func:`solve_indirect` (the loop
itself: :class:`HierarchicalSolver`); the result (:class:`RadiositySolution`) answers
``gather(points, normals) -> indirect lux`` for texels and sensors, and carries ``stats`` and
``error_estimate``.
"""

from .formfactor import point_triangle, triangle_triangle
from .mesh import SolverMesh, build_solver_mesh
from .solver import (HierarchicalSolver, RadiositySolution, SolveStats, SolverSettings,
                     solve_indirect)

__all__ = ["solve_indirect", "HierarchicalSolver", "SolverSettings", "RadiositySolution",
           "SolveStats", "SolverMesh",
           "build_solver_mesh", "point_triangle", "triangle_triangle"]
