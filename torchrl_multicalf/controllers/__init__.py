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
    "CONTROLLERS",
    "CartPoleSwingUpController",
    "ContaminatedZoneAUVController",
    "EnergySwingUpController",
    "LQRCertificate",
    "LQRController",
    "QuadraticValue",
    "TreasureCollectingRobotController",
    "lqr_gain",
    "make_controller",
]

#: The controllers that need no argument, by the name scripts and configs use (``controller:NAME``).
CONTROLLERS = {
    "energy_swing_up": EnergySwingUpController,
    "cartpole_swing_up": CartPoleSwingUpController,
    "contaminated_zone_auv": ContaminatedZoneAUVController,
    "treasure_collecting_robot": TreasureCollectingRobotController,
}


def make_controller(name: str):
    """The controller named ``name`` (a key of :data:`CONTROLLERS`, or its class name), with its published defaults.

    Examples:
        >>> type(make_controller("treasure_collecting_robot")).__name__
        'TreasureCollectingRobotController'
        >>> type(make_controller("EnergySwingUpController")).__name__   # the class name works too
        'EnergySwingUpController'
    """
    by_class = {cls.__name__: cls for cls in CONTROLLERS.values()}
    cls = CONTROLLERS.get(name) or by_class.get(name)
    if cls is None:
        raise ValueError(f"no controller named {name!r}; the controllers are {sorted(CONTROLLERS)}.")
    return cls()
