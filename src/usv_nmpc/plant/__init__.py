from .base import Observation, Plant, check_thrust  # noqa: F401
from .disturbance import Disturbance, DisturbanceField  # noqa: F401
from .heron import HeronParams, HeronPlant  # noqa: F401
from .thrusters import command_to_thrust, thrust_to_command  # noqa: F401
from .factory import PLANT_HELP, make_plant  # noqa: F401
