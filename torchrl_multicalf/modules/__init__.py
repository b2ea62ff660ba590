"""Multi-CALF policy modules."""

from torchrl_multicalf.modules.multicalf_module import MultiCALFModule
from torchrl_multicalf.modules.twin_q_value import TwinQValue

__all__ = ["MultiCALFModule", "TwinQValue"]
