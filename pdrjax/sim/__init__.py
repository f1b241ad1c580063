"""Walk simulator: routes, waist-mounted walker kinematics, magnetic environment and sensor models."""

from pdrjax.sim.distortion import distort_recording as distort_recording
from pdrjax.sim.environment import dipole_field as dipole_field
from pdrjax.sim.environment import earth_field as earth_field
from pdrjax.sim.routes import Route as Route
from pdrjax.sim.routes import figure_eight as figure_eight
from pdrjax.sim.routes import out_and_back as out_and_back
from pdrjax.sim.routes import polyline as polyline
from pdrjax.sim.routes import rectangle as rectangle
from pdrjax.sim.routes import stadium as stadium
from pdrjax.sim.scenario import MIMU_ERROR_RANGES as MIMU_ERROR_RANGES
from pdrjax.sim.scenario import Scenario as Scenario
from pdrjax.sim.scenario import field_disturbance as field_disturbance
from pdrjax.sim.scenario import simulate as simulate
from pdrjax.sim.sensors import BMI160 as BMI160
from pdrjax.sim.sensors import IDEAL as IDEAL
from pdrjax.sim.sensors import MPU9250 as MPU9250
from pdrjax.sim.sensors import SENSOR_PRESETS as SENSOR_PRESETS
from pdrjax.sim.sensors import SensorSpec as SensorSpec
from pdrjax.sim.walker import Gait as Gait

__all__ = [
    "BMI160",
    "IDEAL",
    "MIMU_ERROR_RANGES",
    "MPU9250",
    "SENSOR_PRESETS",
    "Gait",
    "Route",
    "Scenario",
    "SensorSpec",
    "dipole_field",
    "distort_recording",
    "earth_field",
    "field_disturbance",
    "figure_eight",
    "out_and_back",
    "polyline",
    "rectangle",
    "simulate",
    "stadium",
]
