import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, InitTracker, ParallelEnv, SerialEnv, StepCounter, TransformedEnv, check_env_specs

from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.objectives import TerminalCost, TimeFraction
from torchrl_multicalf.testing import MockEnv

# MockEnv's observation is [t, x] with x the sum of the actions: the goal is |x - 2| < 0.5, i.e. x = 2
X_IS_TWO = ((0.0, 2.0), (100.0, 0.5))


def ones(td):
    return td.set("action", torch.ones(*td.batch_size, 1))


def make_env(length: int = 3, max_steps: int | None = None) -> TransformedEnv:
    return TransformedEnv(MockEnv([length]), Compose(StepCounter(max_steps), TerminalCost(box=X_IS_TWO)))


class TestTerminalCost:
    def test_hand_built_tensordict(self):
        step = TensorDict(
            observation=torch.tensor([[0.0, 2.0], [0.0, 3.0], [0.0, 2.0], [0.0, 3.0], [0.0, 3.0]]),
            terminated=torch.tensor([[True], [True], [False], [False], [False]]),
            truncated=torch.tensor([[False], [False], [False], [False], [True]]),
            done=torch.tensor([[True], [True], [False], [False], [True]]),
            batch_size=[5],
        )
        out = TerminalCost(box=X_IS_TWO)(step)
        # done inside, done outside, not done inside, not done outside, truncated outside
        assert out["cost"].tolist() == [[0.0], [1.0], [0.0], [0.0], [1.0]]
        assert out["cost"].dtype == torch.float32

    def test_termination_outside(self):
        env = make_env(3)
        check_env_specs(env)
        ro = env.rollout(6, ones, break_when_any_done=False)
        # x = 1, 2, 3 (terminated outside), then again after the reset
        assert ro["next", "cost"].flatten().tolist() == [0.0, 0.0, 1.0, 0.0, 0.0, 1.0]
        assert ro["next", "done"].flatten().tolist() == [False, False, True, False, False, True]

    def test_truncation_inside_and_outside(self):
        env = make_env(10, max_steps=2)  # StepCounter truncates at x = 2 (inside)
        assert env.rollout(2, ones)["next", "cost"].flatten().tolist() == [0.0, 0.0]
        env = make_env(10, max_steps=1)  # at x = 1 (outside)
        ro = env.rollout(1, ones)
        assert ro["next", "truncated"].item() and not ro["next", "terminated"].item()
        assert ro["next", "cost"].flatten().tolist() == [1.0]

    def test_reset_writes_zero(self):
        reset = make_env().reset()
        assert reset["cost"].tolist() == [[0.0]]

    def test_spec(self):
        spec = make_env().observation_spec["cost"]
        assert (spec.shape, spec.dtype, spec.space.low.item(), spec.space.high.item()) == (
            torch.Size([1, 1]),
            torch.float32,
            0.0,
            1.0,
        )

    def test_callable_goal(self):
        env = TransformedEnv(MockEnv([2, 3]), TerminalCost(lambda obs: obs[..., 1] < 2.5))  # a [*batch] flag
        ro = env.rollout(3, ones, break_when_any_done=False)
        assert ro["next", "cost"][..., 0].tolist() == [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]

    def test_batched_env(self):
        env = TransformedEnv(SerialEnv(2, lambda: MockEnv([3])), Compose(InitTracker(), TerminalCost(box=X_IS_TWO)))
        check_env_specs(env)
        assert env.rollout(3, ones)["next", "cost"][:, 0, :, 0].tolist() == [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]

    def test_inside_compose_before_time_fraction(self):
        # the goal test sees [t, x]; the policy sees [t, x, t / T]
        env = TransformedEnv(MockEnv([3]), Compose(TerminalCost(box=X_IS_TWO), TimeFraction(4, out_key="timed")))
        check_env_specs(env)
        ro = env.rollout(3, ones)
        assert ro["next", "cost"].flatten().tolist() == [0.0, 0.0, 1.0]
        assert ro["next", "timed"].shape == torch.Size([1, 3, 3])

    def test_gym_env(self):
        # the Pendulum goal box never holds at the first steps from a random start: truncated at 3 steps, outside
        box = ((1.0, 0.0, 0.0), (0.05, 0.05, 0.3))
        env = make_gym_env("Pendulum-v1", seed=0, extra_transforms=[StepCounter(3), TerminalCost(box=box)])
        check_env_specs(env)
        assert env.rollout(3)["next", "cost"].flatten().tolist() == [0.0, 0.0, 1.0]

    def test_no_parent_missing_key(self):
        with pytest.raises(KeyError, match="TerminalCost reads 'done', which the tensordict does not hold"):
            TerminalCost(box=X_IS_TWO)(TensorDict(observation=torch.zeros(2, 2), batch_size=[2]))

    def test_mismatched_done_shape(self):
        step = TensorDict(observation=torch.zeros(2, 2), done=torch.zeros(2, dtype=torch.bool), batch_size=[2])
        with pytest.raises(ValueError, match=r"the done flag has shape \[2\] and the goal flag \[2, 1\]"):
            TerminalCost(box=X_IS_TWO)(step)

    def test_needs_one_goal_set(self):
        with pytest.raises(ValueError, match="TerminalCost: GoalFlag needs exactly one goal set"):
            TerminalCost()
        with pytest.raises(TypeError, match="TerminalCost: in_goal must be a callable on the observation; got int"):
            TerminalCost(3)  # type: ignore[arg-type]

    def test_repr(self):
        assert repr(TerminalCost(box=((0, 1), (2, 3)))) == (
            "TerminalCost(box=((0.0, 1.0), (2.0, 3.0)), in_keys=['observation', 'done'], out_key='cost')"
        )


@pytest.mark.slow
def test_parallel_env():
    env = TransformedEnv(ParallelEnv(2, make_env), InitTracker())
    try:
        check_env_specs(env)
        assert env.rollout(3, ones)["next", "cost"][:, 0, :, 0].tolist() == [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    finally:
        env.close()
