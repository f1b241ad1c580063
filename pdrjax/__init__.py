"""pdrjax: magnetometer-aided pedestrian dead reckoning in JAX.

Subpackages follow the flow of data (see the README): ``geometry`` (rotation math and the frame
conventions of the whole package), ``magnetics`` (error model, ellipsoid calibration), and the later
stages as they land.
"""

from pdrjax._platform import avoid_lapack_pool_deadlock

# Before any computation starts the JAX backend (see the function's docstring).
avoid_lapack_pool_deadlock()

from pdrjax import geometry as geometry  # noqa: E402
from pdrjax import magnetics as magnetics  # noqa: E402

__all__ = ["geometry", "magnetics"]
__version__ = "0.1.0"
