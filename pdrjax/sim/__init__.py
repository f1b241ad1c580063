"""Simulation of walks (in progress: routes so far; see issue 4)."""

from pdrjax.sim.routes import Route as Route
from pdrjax.sim.routes import figure_eight as figure_eight
from pdrjax.sim.routes import out_and_back as out_and_back
from pdrjax.sim.routes import polyline as polyline
from pdrjax.sim.routes import rectangle as rectangle
from pdrjax.sim.routes import stadium as stadium

__all__ = ["Route", "figure_eight", "out_and_back", "polyline", "rectangle", "stadium"]
