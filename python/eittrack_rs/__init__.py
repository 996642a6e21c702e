"""eittrack-rs: track a moving target on a conductive surface from EIT voltage frames."""

from ._core import DEFAULT_CONTACT_IMPEDANCE, EitError, SingularSystemError, __version__
from ._forward import ForwardModel
from ._mesh import Mesh, disk_mesh, ring_disk_mesh
from ._protocol import Protocol

__all__ = [
    "DEFAULT_CONTACT_IMPEDANCE",
    "EitError",
    "ForwardModel",
    "Mesh",
    "Protocol",
    "SingularSystemError",
    "__version__",
    "disk_mesh",
    "ring_disk_mesh",
]
