"""The control tasks as published: the fallbacks per trial bit for bit (Pendulum, the cart-pole at the published
precision), the settings, the shipped stages, and the full-horizon guard of their trials."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from studies.control_tasks.tasks import TASKS, run_task_trials
from torchrl_multicalf.agents import from_sb3
from torchrl_multicalf.agents.checkpoint import verify_sha256
from torchrl_multicalf.controllers import CartPoleSwingUpController, EnergySwingUpController
from torchrl_multicalf.evaluation import TrialOutcome

DATA = Path(__file__).resolve().parents[2] / "data"
SHIPPED = Path(__file__).resolve().parents[3] / "checkpoints" / "control_tasks"
SHIPPED_TASKS = ["cartpole", "pendulum"]
PUBLISHED_MEAN = {"pendulum": -373.282558083171, "cartpole": -762.5787818908691}  # main_results.csv, 100 trials


def published_pendulum() -> np.ndarray:
    return np.array((DATA / "pendulum_fallback_trials.txt").read_text().split(), dtype=np.float32)


def published_cartpole() -> tuple[np.ndarray, np.ndarray]:
    """All 100 published cart-pole fallback trials (the first 64, then seeds 20260865-20260900)."""
    rows = [
        line.split()
        for name in ("cartpole_fallback_trials.txt", "cartpole_fallback_trials_65_100.txt")
        for line in (DATA / name).read_text().splitlines()
    ]
    return np.array([int(s) for s, _ in rows]), np.array([float(r) for _, r in rows], dtype=np.float32)


class TestPublishedFallbacks:
    def test_pendulum_bit_for_bit(self):
        out = run_task_trials(TASKS["pendulum"], EnergySwingUpController())
        assert np.array_equal(out.returns, published_pendulum())
        assert out.mean_return == PUBLISHED_MEAN["pendulum"]
        assert out.ci95 == pytest.approx(52.713386914505165, rel=1e-12)  # main_results.csv's half-width
        assert out.goal.all()  # published goal rate: 100%

    def test_pendulum_never_meets_sign_zero(self):
        # EnergySwingUpController kicks with +gain where theta_dot * E == 0 outside the catch; sign() would give 0.
        # On the published trials that never happens, so their numbers cannot tell the two apart.
        ctrl = EnergySwingUpController()
        ties = []

        def policy(obs: torch.Tensor) -> torch.Tensor:
            catch = (obs[:, :1] > ctrl.cos_catch) & (obs[:, 2:3].abs() <= ctrl.catch_speed)
            ties.append(int(((obs[:, 2:3] * ctrl.energy(obs) == 0) & ~catch).sum()))
            return ctrl.torque(obs)

        run_task_trials(TASKS["pendulum"], policy)
        assert len(ties) == 200 and sum(ties) == 0

    def test_cartpole_bit_for_bit(self):
        # the published precision: float32 controller arithmetic, the offset and the clip in float64 (the published
        # brake's np.where promotes there), float64 dynamics from a float64 draw around float32 [0, 0, pi, 0]
        seeds, published = published_cartpole()
        out = run_task_trials(TASKS["cartpole"], CartPoleSwingUpController(action_dtype=torch.float64))
        assert seeds.tolist() == list(range(20260801, 20260901))
        assert np.array_equal(out.seeds, seeds)
        assert np.array_equal(out.returns, published)  # all 100 published trials
        assert out.mean_return == PUBLISHED_MEAN["cartpole"]
        assert out.ci95 == pytest.approx(128.49339571376692, rel=1e-12)  # main_results.csv's half-width
        assert out.goal.all()  # published goal rate: 100%

    def test_cartpole_float32_force_is_close(self):
        # the default controller (a float32 force, what a TorchRL action spec takes): 35 of the 64 published
        # trials exactly, the largest miss 0.096 on a chaotic trial (measured)
        seeds, published = published_cartpole()
        seeds, published = seeds[:64], published[:64]
        out = run_task_trials(TASKS["cartpole"], CartPoleSwingUpController(), seeds=seeds)
        miss = np.abs(out.returns.astype(np.float64) - published.astype(np.float64))
        assert int((miss == 0).sum()) == 35 and float(miss.max()) == 0.095703125

    def test_cartpole_batch_is_the_env(self):
        # run_task_trials steps all trials on one [N, 4] state; each must be its gym.make env's own episode
        seeds = [20260816, 20260801, 20260844]  # two chaotic trials: any difference would grow
        ctrl = CartPoleSwingUpController(action_dtype=torch.float64)
        batched = run_task_trials(TASKS["cartpole"], ctrl, seeds=seeds)
        for i, seed in enumerate(seeds):
            env = gym.make(TASKS["cartpole"].env_id)
            obs, _ = env.reset(seed=seed)
            ret, truncated = np.float32(0.0), False
            while not truncated:
                action = ctrl(TensorDict(observation=torch.from_numpy(obs)))["action"].numpy()
                obs, reward, _, truncated, _ = env.step(action)
                ret = np.float32(ret + np.float32(reward))
            assert ret == batched.returns[i] and np.array_equal(obs, batched.final_observation[i])


class TestRunTaskTrials:
    def test_results(self):
        out = run_task_trials(TASKS["pendulum"], EnergySwingUpController(), seeds=[20260801, 20260806])
        assert isinstance(out, TrialOutcome)
        assert out.seeds.tolist() == [20260801, 20260806]
        assert out.returns.dtype == np.float32 and out.final_observation.shape == (2, 3)
        assert out.returns.tolist() == published_pendulum()[[0, 5]].tolist()
        assert out.mean_return == float(out.returns.mean(dtype=np.float64))

    def test_goal_box(self):
        # a policy that does nothing: hanging cart-poles never reach the goal
        out = run_task_trials(TASKS["cartpole"], lambda obs: torch.zeros(obs.shape[0], 1), seeds=[1, 2])
        assert out.goal.tolist() == [False, False]

    def test_episode_shorter_than_the_horizon(self):
        short = dataclasses.replace(TASKS["pendulum"], horizon=201)  # Pendulum-v1 truncates at 200
        with pytest.raises(RuntimeError, match="an episode of Pendulum-v1 ended at step 200 of the horizon 201"):
            run_task_trials(short, EnergySwingUpController(), seeds=[0])

    def test_not_a_task(self):
        with pytest.raises(TypeError, match="task must be a ControlTask .* got str"):
            run_task_trials("pendulum", EnergySwingUpController())  # type: ignore[arg-type]


class TestControlTasks:
    def test_published_settings(self):
        pendulum, cartpole = TASKS["pendulum"], TASKS["cartpole"]
        assert pendulum.seeds == tuple(range(20260801, 20260831)) + tuple(range(20260831, 20260901))
        assert cartpole.seeds == tuple(range(20260801, 20260901))
        assert (pendulum.horizon, cartpole.horizon) == (200, gym.spec(cartpole.env_id).max_episode_steps)
        assert (pendulum.train_seed, pendulum.total_timesteps, pendulum.final_learning_rate) == (6, 102_000, None)
        assert (cartpole.train_seed, cartpole.total_timesteps, cartpole.final_learning_rate) == (45, 600_000, 1e-5)
        published = {
            (row[0], row[1]): float(row[4])
            for row in (line.split(",") for line in (DATA / "main_results_base.csv").read_text().splitlines()[1:])
        }
        assert pendulum.stage_returns == {stage: published["pendulum", stage] for stage in ("Low", "Mid", "High")}
        assert cartpole.stage_returns == {stage: published["cartpole", stage] for stage in ("Low", "Mid", "High")}
        assert [round(v) for v in cartpole.stage_returns.values()] == [-1156, -884, -625]
        assert pendulum.stage_frames == {"Low": 9_000, "Mid": 33_000, "High": 96_000}
        assert cartpole.stage_frames == {"Low": 159_000, "Mid": 285_000, "High": 390_000}


class TestShippedStages:
    def test_every_task_ships_three_stages(self):
        assert sorted(p.name for p in SHIPPED.iterdir()) == sorted(SHIPPED_TASKS)
        for task in SHIPPED_TASKS:
            listed = [line.split()[1] for line in (SHIPPED / task / "SHA256SUMS").read_text().splitlines()]
            assert sorted(p.name for p in (SHIPPED / task).glob("*.zip")) == sorted(listed)
            assert [name.split("_")[1] for name in listed] == ["low", "mid", "high"]

    @pytest.mark.parametrize("task", SHIPPED_TASKS)
    @pytest.mark.parametrize("stage", ["Low", "Mid", "High"])
    def test_stage_reproduces_its_registration(self, task, stage):
        stages = json.loads((SHIPPED / task / "stages.json").read_text())
        registered = stages["stages"][stage]
        path = SHIPPED / task / f"ppo_{stage.lower()}_{registered['selected_steps']}_steps.zip"
        assert verify_sha256(path) is True
        actor, _ = from_sb3(path, algo="ppo")
        out = run_task_trials(TASKS[task], actor)
        if task == "cartpole":  # selected before the env drew its start states as published: kept, re-measured
            now = stages["published_reset"]["stages"][stage]
            assert now["steps"] == registered["selected_steps"]
            expected = (now["return"], now["goal_rate"])
        else:
            expected = (registered["selected_return"], registered["selected_goal_rate"])
        assert (out.mean_return, float(out.goal.mean())) == expected
