"""Multi-CALF for TorchRL: combine a reward-seeking base policy with a goal-reaching alternative."""

__version__ = "0.1.0"

from torchrl_multicalf import functional, schedules
from torchrl_multicalf.compile import compile_policy, compile_settings, policy_guard_filter
from torchrl_multicalf.envs.multicalf_transform import MultiCALFTransform
from torchrl_multicalf.export import export_policy
from torchrl_multicalf.modules.multicalf_module import MultiCALFModule
from torchrl_multicalf.modules.rule import MultiCALFRule
from torchrl_multicalf.modules.twin_q_value import TwinQValue
from torchrl_multicalf.schedules import GeometricRelax, PolynomialRelax, RelaxSchedule

__all__ = [
    "GeometricRelax",
    "MultiCALFModule",
    "MultiCALFRule",
    "MultiCALFTransform",
    "PolynomialRelax",
    "RelaxSchedule",
    "TwinQValue",
    "__version__",
    "compile_policy",
    "compile_settings",
    "export_policy",
    "functional",
    "policy_guard_filter",
    "schedules",
]
