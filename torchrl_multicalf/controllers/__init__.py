"""Alternative policies that come with certificates: the controllers and critics of the paper's guarantee checks.

Each is a ``TensorDictModuleBase`` that plugs into :class:`~torchrl_multicalf.MultiCALFModule` as the
alternative's actor or critic.
"""

from torchrl_multicalf.controllers.cartpole_swing_up import CartPoleSwingUpController
from torchrl_multicalf.controllers.contaminated_zone_auv import ContaminatedZoneAUVController
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.controllers.quadratic_value import QuadraticValue
from torchrl_multicalf.controllers.treasure_collecting_robot import TreasureCollectingRobotController

__all__ = [
    "CartPoleSwingUpController",
    "ContaminatedZoneAUVController",
    "EnergySwingUpController",
    "LQRCertificate",
    "LQRController",
    "QuadraticValue",
    "TreasureCollectingRobotController",
    "lqr_gain",
]
