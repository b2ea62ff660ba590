import pytest
import torch
from torchrl.envs import Compose, InitTracker, SerialEnv, TransformedEnv, check_env_specs

from torchrl_multicalf.envs import GoalFlag, in_goal_box, make_gym_env
from torchrl_multicalf.testing import MockEnv

PENDULUM_BOX = ((1.0, 0.0, 0.0), (0.05, 0.05, 0.3))


class TestInGoalBox:
    def test_strictly_inside(self):
        obs = torch.tensor([[1.0, 0.0, 0.0], [0.95, 0.0, 0.0], [1.0, -0.0499, -0.2999], [1.0, 0.05, 0.0]])
        assert in_goal_box(obs, *PENDULUM_BOX).flatten().tolist() == [True, False, True, False]

    def test_float64_comparison(self):
        # 0.3 in float32 is 0.30000001: outside |omega| < 0.3, as the published float64 test says
        assert in_goal_box(torch.tensor([[1.0, 0.0, 0.3]]), *PENDULUM_BOX).item() is False

    def test_wrong_sizes(self):
        with pytest.raises(ValueError, match=r"the goal box has 3 coordinates, but the observation has shape \(2, 5\)"):
            in_goal_box(torch.zeros(2, 5), *PENDULUM_BOX)
        with pytest.raises(ValueError, match="center and half_widths must be two sequences of one length; got 3 and 2"):
            in_goal_box(torch.zeros(2, 3), (0, 0, 0), (1, 1))


class TestGoalFlag:
    def test_box_on_reset_and_steps(self):
        env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), GoalFlag(box=((2.0, 0.0), (0.5, 100.0)))))
        check_env_specs(env)
        ro = env.rollout(4, lambda td: td.set("action", torch.zeros(2, 1)), break_when_any_done=False)
        # MockEnv's first observation entry is the step index: |t - 2| < 0.5 only at t = 2
        assert ro["next", "in_goal"][..., 0].tolist() == [[False, True, False, False], [False, True, False, False]]
        assert ro["in_goal"][:, 0].tolist() == [[False], [False]]

    def test_callable(self):
        flag = GoalFlag(lambda obs: obs[..., 0] >= 1)  # a [*batch] flag is given its trailing dimension
        assert flag.in_goal(torch.tensor([[0.0, 1.0], [1.0, 0.0]])).tolist() == [[False], [True]]

    def test_batched_env(self):
        env = TransformedEnv(SerialEnv(2, lambda: MockEnv([3])), GoalFlag(box=((0.0, 0.0), (0.5, 0.5))))
        check_env_specs(env)
        assert env.reset()["in_goal"].tolist() == [[[True]], [[True]]]  # two MockEnvs of batch [1]

    def test_gym_env(self):
        env = make_gym_env("Pendulum-v1", num_envs=2, seed=0, extra_transforms=[GoalFlag(box=PENDULUM_BOX)])
        check_env_specs(env)

    def test_callable_with_a_wrong_shape(self):
        flag = GoalFlag(lambda obs: obs > 0)
        with pytest.raises(
            ValueError, match=r"in_goal gave a flag of shape \[2, 2\] for observations of shape \[2, 2\]"
        ):
            flag.in_goal(torch.zeros(2, 2))

    def test_needs_one_goal_set(self):
        with pytest.raises(ValueError, match="GoalFlag needs exactly one goal set"):
            GoalFlag()
        with pytest.raises(ValueError, match="GoalFlag needs exactly one goal set"):
            GoalFlag(lambda obs: obs, box=PENDULUM_BOX)
        with pytest.raises(TypeError, match="in_goal must be a callable on the observation; got int"):
            GoalFlag(3)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="box must be \\(center, half_widths\\)"):
            GoalFlag(box=(1.0, 2.0, 3.0))  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="got 3 and 2 values"):
            GoalFlag(box=((0, 0, 0), (1, 1)))

    def test_repr(self):
        assert repr(GoalFlag(box=((0, 1), (2, 3)))) == (
            "GoalFlag(box=((0.0, 1.0), (2.0, 3.0)), in_key='observation', out_key='in_goal')"
        )
