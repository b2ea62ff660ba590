"""SimulatorCritic: exact H-step returns from the real env's state, termination, discount, bootstrap, Multi-CALF."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.episode_index import EpisodeIndex
from torchrl_multicalf.envs.simulator_state import SIMULATOR_STATE_KEY
from torchrl_multicalf.modules.simulator_critic import SimulatorCritic
from torchrl_multicalf.testing import ConstantActor, LinearValue

pytestmark = pytest.mark.mujoco

TD3 = "checkpoints/hopper-v5/td3.pt"
PPO = "checkpoints/hopper-v5/ppo.pt"
PUSH = ConstantActor([1.0, 1.0, 1.0])  # Hopper-v5 falls within ~22 steps under it


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def td3():
    return load_td3(TD3)


@pytest.fixture(scope="module")
def ppo():
    return load_ppo(PPO)


def hopper(num_envs=3, **kwargs):
    return make_gym_env("Hopper-v5", num_envs=num_envs, seed=0, simulator_state=True, **kwargs)


def advance(env, actor, steps):
    """The root tensordict after ``steps`` real steps of ``actor`` (no episode may end meanwhile)."""
    td = env.reset()
    for _ in range(steps):
        td = env.step_mdp(env.step(actor(td)))
    return td


class TestSimulatorCritic:
    def test_exact_h_step_return(self, td3):
        actor, _ = td3
        env = hopper()
        td = advance(env, actor, 30)
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=20, gamma=1.0)
        out = critic.simulate(td)
        value = critic(td.clone())["simulated_value"]
        real = env.rollout(20, actor, auto_reset=False, tensordict=td.clone())
        assert not real["next", "done"].any()
        # the states, observations and the number of steps are the real env's, bit for bit
        assert torch.equal(out[SIMULATOR_STATE_KEY], real["next", SIMULATOR_STATE_KEY][:, -1])
        assert torch.equal(out["observation"], real["next", "observation"][:, -1])
        assert out["steps"].flatten().tolist() == [20, 20, 20]
        # the rewards differ by the env's float32 rounding of each reward only
        real_return = real["next", "reward"].double().sum(1)
        assert (out["return"] - real_return).abs().max().item() < 1e-5
        assert (value.double() - real_return).abs().max().item() < 1e-5
        assert value.shape == (3, 1) and value.dtype == torch.float32

    def test_termination_inside_the_horizon_stops_the_sum(self):
        env = hopper(2)
        td = env.reset()
        constant = LinearValue([0.0] * 11, bias=1000.0)
        critic = SimulatorCritic(PUSH, "Hopper-v5", horizon=50, gamma=1.0, value=constant)
        out = critic.simulate(td)
        real = env.rollout(50, PUSH, auto_reset=False, tensordict=td.clone(), break_when_any_done=False)
        done = real["next", "terminated"].squeeze(-1)
        first = done.int().argmax(1)  # the step that terminates each episode
        assert done.any(1).all()
        assert out["steps"].flatten().tolist() == (first + 1).tolist()
        assert out["terminated"].flatten().tolist() == [True, True]
        assert out["truncated"].flatten().tolist() == [False, False]
        for i in range(2):
            real_return = real["next", "reward"][i, : first[i] + 1].double().sum()
            assert abs(out["return"][i].item() - real_return.item()) < 1e-5
        # the sum stops at the termination: neither the later rewards nor the critic at the horizon count
        assert torch.equal(critic(td.clone())["simulated_value"], out["return"].float())

    def test_first_episode_key_simulates_first_episodes_only(self):
        env = hopper(2, extra_transforms=[EpisodeIndex()])
        critic = SimulatorCritic(PUSH, "Hopper-v5", horizon=5, gamma=1.0, first_episode_key="episode_index")
        every = SimulatorCritic(PUSH, "Hopper-v5", horizon=5, gamma=1.0)
        ro = env.rollout(40, PUSH, break_when_any_done=False)  # both fall within ~22 steps, then restart
        index = ro["episode_index"].squeeze(-1)
        assert index[:, 0].tolist() == [0, 0] and index[:, -1].tolist() == [1, 1]
        value = critic(ro.clone())["simulated_value"].squeeze(-1)
        reference = every(ro.clone())["simulated_value"].squeeze(-1)
        first = index == 0
        assert torch.equal(value[first], reference[first])
        assert value[~first].isnan().all() and not reference.isnan().any()

    def test_bootstrap_when_the_episode_goes_on(self):
        env = hopper(2)
        td = env.reset()
        constant = LinearValue([0.0] * 11, bias=1000.0)
        critic = SimulatorCritic(PUSH, "Hopper-v5", horizon=10, gamma=0.9, value=constant)
        out = critic.simulate(td)
        assert out["steps"].flatten().tolist() == [10, 10]
        value = critic(td.clone())["simulated_value"]
        assert torch.allclose(value.double(), out["return"] + 0.9**10 * 1000.0, rtol=0, atol=1e-4)

    def test_discounted_return_with_learned_critic(self, td3):
        actor, _ = td3
        env = hopper(2)
        td = advance(env, actor, 10)
        weights = [0.5, -1.0, 2.0, 0.25, 1.0, 0.1, -0.3, 0.2, 0.05, -0.1, 0.4]
        linear = LinearValue(weights, bias=3.0)
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=8, gamma=0.9, value=linear)
        value = critic(td.clone())["simulated_value"].double()
        real = env.rollout(8, actor, auto_reset=False, tensordict=td.clone())
        discounts = 0.9 ** torch.arange(8, dtype=torch.float64)
        expected = (real["next", "reward"].double().squeeze(-1) * discounts).sum(1, keepdim=True)
        last_obs = real["next", "observation"][:, -1].double()
        expected += 0.9**8 * ((last_obs * torch.tensor(weights, dtype=torch.float64)).sum(-1, keepdim=True) + 3.0)
        assert (value - expected).abs().max().item() < 1e-4

    def test_q_critic_at_the_horizon_gets_the_policy_action(self, td3):
        actor, twin_q = td3
        env = hopper(2)
        td = advance(env, actor, 5)
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=4, gamma=0.99, value=twin_q)
        out = critic.simulate(td)
        horizon_td = actor(TensorDict(observation=out["observation"], batch_size=[2]))
        q = twin_q(horizon_td)["state_action_value"].double()
        value = critic(td.clone())["simulated_value"].double()
        assert torch.allclose(value, out["return"] + 0.99**4 * q, rtol=0, atol=1e-4)

    def test_truncation_at_the_time_limit(self, td3):
        actor, _ = td3
        env = hopper(2, max_episode_steps=25)
        td = advance(env, actor, 18)
        assert td["step_count"].flatten().tolist() == [18, 18]
        constant = LinearValue([0.0] * 11, bias=1000.0)
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=20, gamma=1.0, value=constant, max_episode_steps=25)
        assert critic.in_keys == ["observation", SIMULATOR_STATE_KEY, "step_count"]
        out = critic.simulate(td)
        assert out["steps"].flatten().tolist() == [7, 7]
        assert out["truncated"].flatten().tolist() == [True, True]
        real = env.rollout(7, actor, auto_reset=False, tensordict=td.clone())
        assert real["next", "truncated"][:, -1].flatten().tolist() == [True, True]
        assert (out["return"] - real["next", "reward"].double().sum(1)).abs().max().item() < 1e-5
        assert torch.equal(critic(td.clone())["simulated_value"], out["return"].float())  # no bootstrap

    def test_q_function_takes_the_given_first_action(self, td3):
        actor, _ = td3
        env = hopper(2)
        td = advance(env, actor, 5)
        v = SimulatorCritic(actor, "Hopper-v5", horizon=6, gamma=1.0)
        q = SimulatorCritic(actor, "Hopper-v5", horizon=6, gamma=1.0, q_function=True)
        assert q.in_keys == ["observation", SIMULATOR_STATE_KEY, "action"]
        own = actor(td.clone())
        assert torch.equal(q(own.clone())["simulated_value"], v(td.clone())["simulated_value"])
        other = td.clone().set("action", torch.full((2, 3), -0.5))
        q_other = q(other.clone())["simulated_value"].double()
        first = env.step(other.clone())
        rest = env.rollout(5, actor, auto_reset=False, tensordict=env.step_mdp(first))
        expected = first["next", "reward"].double() + rest["next", "reward"].double().sum(1)
        assert (q_other - expected).abs().max().item() < 1e-5
        assert not torch.allclose(q_other, v(td.clone())["simulated_value"].double())

    def test_stochastic_policy_is_simulated_deterministically(self, ppo):
        actor, _ = ppo
        env = hopper(2)
        td = env.reset()
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=5)
        with set_exploration_type(ExplorationType.RANDOM):
            first = critic(td.clone())["simulated_value"]
            second = critic(td.clone())["simulated_value"]
        assert torch.equal(first, second)
        sampling = SimulatorCritic(actor, "Hopper-v5", horizon=5, exploration_type=None)
        torch.manual_seed(0)
        with set_exploration_type(ExplorationType.RANDOM):
            assert not torch.equal(sampling(td.clone())["simulated_value"], first)

    def test_batch_of_two_dims(self, td3):
        actor, _ = td3
        env = hopper(2)
        rollout = env.rollout(3, actor)
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=3)
        values = critic(rollout.clone())["simulated_value"]
        assert values.shape == (2, 3, 1)
        for t in range(3):
            assert torch.equal(values[:, t], critic(rollout[:, t].clone())["simulated_value"])

    def test_large_batch_in_chunks(self, td3):
        actor, _ = td3
        rollout = hopper(2).rollout(3, actor)
        whole = SimulatorCritic(actor, "Hopper-v5", horizon=3).simulate(rollout)
        chunked = SimulatorCritic(actor, "Hopper-v5", horizon=3, max_shadows=4)
        assert (chunked.simulate(rollout) == whole).all()
        assert len(chunked._shadows) == 4

    def test_unbatched_env(self, td3):
        actor, _ = td3
        env = hopper(1)
        td = env.reset()
        value = SimulatorCritic(actor, "Hopper-v5", horizon=5, gamma=1.0)(td.clone())["simulated_value"]
        real = env.rollout(5, actor, auto_reset=False, tensordict=td.clone())
        assert value.shape == (1,)
        assert abs(value.item() - real["next", "reward"].double().sum().item()) < 1e-5

    def test_pickles_and_copies_without_its_shadows(self, td3):
        actor, _ = td3
        critic = SimulatorCritic(actor, "Hopper-v5", horizon=3)
        td = hopper(2).reset()
        expected = critic(td.clone())["simulated_value"]
        for clone in (pickle.loads(pickle.dumps(critic)), copy.deepcopy(critic)):
            assert clone._shadows == [] and len(critic._shadows) == 2
            assert torch.equal(clone(td.clone())["simulated_value"], expected)

    def test_in_multicalf_module(self, td3, ppo):
        (td3_actor, _), (ppo_actor, _) = td3, ppo
        base_value = SimulatorCritic(td3_actor, "Hopper-v5", horizon=3)
        alt_value = SimulatorCritic(ppo_actor, "Hopper-v5", horizon=3)
        policy = MultiCALFModule(
            td3_actor, base_value, ppo_actor, alt_value, relax=GeometricRelax(p_relax=0.8, decay=0.99), seed=0
        )
        assert SIMULATOR_STATE_KEY in policy.in_keys
        env = hopper(2, extra_transforms=[policy.make_tensordict_primer()])
        rollout = env.rollout(6, policy, break_when_any_done=False)
        use_base = rollout["multicalf", "use_base"]
        action = torch.where(use_base, rollout["multicalf", "action_base"], rollout["multicalf", "action_alt"])
        assert torch.equal(rollout["action"], action)
        for t in range(6):
            step = rollout[:, t].clone()
            assert torch.equal(rollout["multicalf", "value_base"][:, t], base_value(step.clone())["simulated_value"])
            assert torch.equal(rollout["multicalf", "value_alt"][:, t], alt_value(step.clone())["simulated_value"])
        assert rollout["multicalf", "value_base"].abs().sum() > 0


class TestSimulatorCriticErrors:
    def test_missing_state(self, td3):
        critic = SimulatorCritic(td3[0], "Hopper-v5", horizon=2)
        td = make_gym_env("Hopper-v5", num_envs=2, seed=0).reset()
        with pytest.raises(KeyError, match="simulator_state.*make_gym_env\\(..., simulator_state=True\\)"):
            critic(td)

    def test_float32_state(self, td3):
        critic = SimulatorCritic(td3[0], "Hopper-v5", horizon=2)
        td = hopper(2).reset()
        td[SIMULATOR_STATE_KEY] = td[SIMULATOR_STATE_KEY].float()
        with pytest.raises(ValueError, match="must be a float64 MuJoCo state of shape \\[\\*batch, 58\\].*float32"):
            critic(td)

    def test_not_mujoco(self):
        critic = SimulatorCritic(ConstantActor([0.0]), "Pendulum-v1", horizon=2)
        td = TensorDict(observation=torch.zeros(2, 3), simulator_state=torch.zeros(2, 4, dtype=torch.float64))
        td.batch_size = [2]
        with pytest.raises(TypeError, match="expected a Gymnasium MuJoCo env"):
            critic(td)

    @pytest.mark.parametrize("horizon", [0, 2.5, True])
    def test_bad_horizon(self, horizon):
        with pytest.raises(ValueError, match="horizon must be an int >= 1"):
            SimulatorCritic(PUSH, "Hopper-v5", horizon=horizon)

    def test_bad_gamma(self):
        with pytest.raises(ValueError, match="gamma must be in \\[0, 1\\]; got 1.5"):
            SimulatorCritic(PUSH, "Hopper-v5", horizon=2, gamma=1.5)

    def test_bad_max_shadows(self):
        with pytest.raises(ValueError, match="max_shadows must be an int >= 1; got 0"):
            SimulatorCritic(PUSH, "Hopper-v5", horizon=2, max_shadows=0)

    def test_bad_max_episode_steps(self):
        with pytest.raises(ValueError, match="max_episode_steps must be a positive int or None; got 0"):
            SimulatorCritic(PUSH, "Hopper-v5", horizon=2, max_episode_steps=0)

    def test_policy_not_a_module(self):
        with pytest.raises(TypeError, match="policy must be a tensordict.nn.TensorDictModuleBase"):
            SimulatorCritic(lambda td: td, "Hopper-v5", horizon=2)

    def test_value_with_two_out_keys(self, td3):
        with pytest.raises(ValueError, match="value must write exactly one out_key"):
            SimulatorCritic(PUSH, "Hopper-v5", horizon=2, value=td3[0])

    def test_env_name_not_a_string(self):
        with pytest.raises(TypeError, match="env_name must be a Gymnasium id"):
            SimulatorCritic(PUSH, make_gym_env, horizon=2)

    def test_policy_without_the_action(self):
        critic = SimulatorCritic(ConstantActor([0.0, 0.0, 0.0], out_key="act"), "Hopper-v5", horizon=2)
        with pytest.raises(KeyError, match="did not write the action key 'action'"):
            critic(hopper(2).reset())
