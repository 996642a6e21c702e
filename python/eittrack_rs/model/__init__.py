"""The physical model: meshes, measurement protocols, the FEM forward model and the one-step
reconstruction built from its Jacobian."""

from .forward import ForwardModel
from .mesh import Mesh, as_mesh, disk_mesh, ring_disk_mesh
from .protocol import Protocol, as_protocol
from .reconstruction import DEFAULT_LAM, jac_matrix

__all__ = [
    "DEFAULT_LAM",
    "ForwardModel",
    "Mesh",
    "Protocol",
    "as_mesh",
    "as_protocol",
    "disk_mesh",
    "jac_matrix",
    "ring_disk_mesh",
]
