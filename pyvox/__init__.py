"""pyvox: portable OpenCL voxelization and SGGX level of detail for microgeometry."""
from importlib.metadata import PackageNotFoundError, version as _version

from . import sggx, rng
from .cl import devices, select_device
from .errors import BuildError, DeviceError, PyvoxError
from .lod import build_lod

try:
    __version__ = _version("pyvox")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0.0.0+unknown"

__all__ = ["devices", "select_device", "sggx", "rng", "build_lod", "BuildError", "DeviceError",
           "PyvoxError", "__version__"]

from .mesh import Mesh  # noqa: E402
from .volume import LodLevel, LodPyramid, SparseVolume, load  # noqa: E402
from .voxelize import voxelize  # noqa: E402

__all__ += ["Mesh", "SparseVolume", "LodLevel", "LodPyramid", "load", "voxelize"]

from .render import Camera, render  # noqa: E402
from .image import read_image, write_image  # noqa: E402
from . import export  # noqa: E402

__all__ += ["Camera", "render", "read_image", "write_image", "export"]

from . import cluster  # noqa: E402  (Dask is imported only when a cluster is used)

from . import metrics  # noqa: E402

__all__ += ["metrics"]

from .curves import Curves  # noqa: E402
from . import procedural  # noqa: E402
from . import voxelize_curves as _voxelize_curves  # noqa: E402,F401  (registers Curves with voxelize)

__all__ += ["Curves", "procedural"]
