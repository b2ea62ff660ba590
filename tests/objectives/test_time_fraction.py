import pickle

import pytest
import torch
from torchrl.envs import SerialEnv, TransformedEnv, check_env_specs

from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.objectives import TimeFraction
from torchrl_multicalf.testing import MockEnv


def ones(td):
    return td.set("action", torch.ones(*td.batch_size, 1))


class TestTimeFraction:
    def test_appends_t_over_T(self):
        env = TransformedEnv(MockEnv([3, 5]), TimeFraction(4, out_key="timed"))
        check_env_specs(env)
        ro = env.rollout(4, ones, break_when_any_done=False)
        # the first env resets after 3 steps, the second runs on
        assert ro["time_fraction"][..., 0].tolist() == [[0.0, 0.25, 0.5, 0.0], [0.0, 0.25, 0.5, 0.75]]
        assert torch.equal(ro["timed"][..., :2], ro["observation"])
        assert torch.equal(ro["timed"][..., 2:], ro["time_fraction"])

    def test_replaces_the_observation(self):
        env = make_gym_env("Pendulum-v1", seed=0, extra_transforms=[TimeFraction(8)])
        check_env_specs(env)
        assert env.observation_spec["observation"].shape == torch.Size([4])
        ro = env.rollout(3)
        assert ro["next", "observation"][:, 3].tolist() == [0.125, 0.25, 0.375]
        assert ro["observation"][0, 3].item() == 0.0

    def test_truncate(self):
        env = TransformedEnv(MockEnv([10]), TimeFraction(2, out_key="timed", truncate=True))
        ro = env.rollout(5, ones, break_when_any_done=False)
        assert ro["next", "truncated"].flatten().tolist() == [False, True, False, True, False]
        assert ro["next", "time_fraction"].flatten().tolist() == [0.5, 1.0, 0.5, 1.0, 0.5]

    def test_no_truncation_by_default(self):
        env = TransformedEnv(MockEnv([10]), TimeFraction(2, out_key="timed"))
        ro = env.rollout(3, ones)
        assert ro["next", "done"].flatten().tolist() == [False, False, False]
        assert ro["next", "time_fraction"].flatten().tolist() == [0.5, 1.0, 1.5]

    def test_batched_env(self):
        env = TransformedEnv(SerialEnv(2, lambda: MockEnv([3])), TimeFraction(4, out_key="timed"))
        check_env_specs(env)

    def test_pickles(self):
        # the fraction is a functools.partial, not a lambda: the transform travels to ParallelEnv workers
        restored = pickle.loads(pickle.dumps(TimeFraction(4)))
        assert restored.max_steps == 4

    @pytest.mark.parametrize("max_steps", [0, -3, 2.5, True])
    def test_bad_max_steps(self, max_steps):
        with pytest.raises(ValueError, match=r"max_steps must be a positive int \(the horizon T\)"):
            TimeFraction(max_steps)

    def test_bad_truncate(self):
        with pytest.raises(TypeError, match="truncate must be True or False; got 1"):
            TimeFraction(4, truncate=1)  # type: ignore[arg-type]
