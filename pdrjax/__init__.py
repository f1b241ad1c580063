"""pdrjax: magnetometer-aided pedestrian dead reckoning in JAX.

Subpackages follow the flow of data (see the README): ``geometry`` (rotation math and the frame
conventions of the whole package), ``magnetics`` (error model, ellipsoid calibration), and the later
stages as they land.
"""

from pdrjax import geometry as geometry
from pdrjax import magnetics as magnetics

__all__ = ["geometry", "magnetics"]
__version__ = "0.1.0"
