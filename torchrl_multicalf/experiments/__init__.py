"""The experiment kit that reproduces our results: not needed to combine policies.

Training helpers (:mod:`~torchrl_multicalf.experiments.training`, the scripts' error reporting
:mod:`~torchrl_multicalf.experiments.cli`,
:class:`~torchrl_multicalf.experiments.training_schedule.TrainingSchedule`, the update steps
:class:`~torchrl_multicalf.experiments.ppo_update.PPOUpdate` and
:class:`~torchrl_multicalf.experiments.td3_update.TD3Update`, the episode counts of a lean training env
:class:`~torchrl_multicalf.experiments.episode_tracker.EpisodeTracker`), evaluation statistics
(:mod:`~torchrl_multicalf.experiments.evaluation`, :mod:`~torchrl_multicalf.experiments.stats`), the
observed guarantee quantities (:mod:`~torchrl_multicalf.experiments.guarantees`), and the test envs of the
guarantee checks (:class:`~torchrl_multicalf.experiments.linear_system.LinearSystemEnv`,
:func:`~torchrl_multicalf.experiments.linear_system.make_linear_system_env`, the shared LQR design
:class:`~torchrl_multicalf.experiments.double_integrator_lqr.DoubleIntegratorLQR`,
:class:`~torchrl_multicalf.experiments.goal_distance.BoxGoalDistance`,
:class:`~torchrl_multicalf.experiments.episode_max.EpisodeMax`), and the simulator tools of issue #28 for
Gymnasium MuJoCo envs (:class:`~torchrl_multicalf.experiments.simulator_state.SimulatorState`, which writes the
simulator state each step, :class:`~torchrl_multicalf.experiments.simulator_critic.SimulatorCritic`, which values
a policy by simulating it from there, and :class:`~torchrl_multicalf.experiments.lookahead.LookaheadSelector`).

The scripts' own logic lives here too, so that each script only reads its config and calls it: the evaluation's
paired comparisons, episode cache and files (:mod:`~torchrl_multicalf.experiments.paired_comparison`,
:mod:`~torchrl_multicalf.experiments.episode_cache`, :mod:`~torchrl_multicalf.experiments.evaluation_report`), the
aggregation of a sweep (:mod:`~torchrl_multicalf.experiments.aggregation`), the guarantee checks
(:mod:`~torchrl_multicalf.experiments.guarantee_checks`, :mod:`~torchrl_multicalf.experiments.guarantee_report`)
and the paper-like pairs of the ladder (:mod:`~torchrl_multicalf.experiments.paper_like_pairs`).
"""
