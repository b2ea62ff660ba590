"""Check the paper's guarantees against observed runs on a linear system with bounded noise.

``x' = A x + B u + w`` (a double integrator, ``|w|_inf <= w_max``), goal set ``G = {|x| <= r_G}``.
The alternative is LQR, whose goal-reaching certificate ``beta(d, t)`` (and so ``tau_f`` and
Theorem 2's overshoot bound ``delta``) is computed in closed form
(:class:`~torchrl_multicalf.controllers.lqr_certificate.LQRCertificate`). The base is an LQR controller steering to
a wrong point ``c`` with critic ``-(x-c)'P(x-c)``, so it keeps looking better to the rule while it
pulls away from G: a stress case. Runs base alone, alternative alone, and Multi-CALF with
``monotone_guard`` off and on, over ``env.num_envs`` episodes, and writes ``report.md``,
``report.json`` and figures. Run ``python -m studies.guarantees.verify``.

``task=pendulum`` runs ``Pendulum-v1`` instead: the alternative is the energy swing-up controller
with its fitted value (``scripts/fit_value.py``) and the goal set a box around upright. Two bases
(``pendulum.bases``): the shipped TD3 agent trained briefly on the task with the project's own
builder (its critic the min of its twin Q-functions at its own action), and, as a stress case, a
deliberately bad controller that pumps energy *away* from upright while its critic (the negated
alternative value) reports progress. No closed-form ``tau_f`` exists there; the report gives the
goal-reaching rates, base-action counts, observed reaching times and the 200-step returns.

The checks are :mod:`studies.guarantees.report` (the runs, the report and the figures) and
:mod:`studies.guarantees.checks` (the policies, envs and per-run summaries).
"""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig

from studies.guarantees.report import verify_linear, verify_pendulum
from torchrl_multicalf.cli import report_errors


@hydra.main(config_path="conf", config_name="verify_guarantees", version_base="1.3")
@report_errors("verification")
def main(cfg: DictConfig) -> dict:
    out = Path(cfg.output.dir) if cfg.output.dir else Path(HydraConfig.get().runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.task == "pendulum":
        report, md = verify_pendulum(cfg, out, get_original_cwd())  # relative paths: from the launch folder
    elif cfg.task == "linear":
        report, md = verify_linear(cfg, out)
    else:
        raise ValueError(f"task must be 'linear' or 'pendulum'; got {cfg.task!r}.")
    print(md)
    return report


if __name__ == "__main__":
    main()
