from .base import Observation, Plant, PlantLimits, PlantOutputError, check_observation, check_thrust, plant_limits  # noqa: F401
from .disturbance import Disturbance, DisturbanceField  # noqa: F401
from .heron import HERON_LIMITS, HeronParams, HeronPlant  # noqa: F401
from .thrusters import command_to_thrust, thrust_to_command  # noqa: F401
from .factory import (  # noqa: F401
    PLANT_ARG_HELP, PLANT_HELP, PlantArgError, PlantSpecError, available_plants, make_plant, parse_plant_args,
)
from .wrappers import ActuationLatency, MeasurementNoise, disturbed_plant  # noqa: F401
