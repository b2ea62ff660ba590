"""TimedPolicy gives the actor what training's TimeFraction gave it, bit for bit."""

import torch
from tensordict import TensorDict

from studies.lagrangian.evaluate_snapshots import TimedPolicy
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.objectives import TimeFraction


class Recorder:
    def __init__(self):
        self.seen = []

    def __call__(self, td: TensorDict) -> TensorDict:
        self.seen.append(td["observation"].clone())
        return td.set("action", torch.zeros(td.shape[0], 1))


def test_the_actor_sees_the_training_observation():
    env = make_gym_env("Pendulum-v1", num_envs=2, seed=3, extra_transforms=[TimeFraction(200)])
    rollout = env.rollout(200, lambda td: td.set("action", torch.zeros(2, 1)))
    recorder = Recorder()
    policy = TimedPolicy(recorder, horizon=200)
    for t in range(200):
        policy(rollout["observation"][:, t, :3])
    assert torch.equal(torch.stack(recorder.seen, dim=1), rollout["observation"])
