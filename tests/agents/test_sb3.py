"""from_sb3: SB3 models trained here as branches, compared with SB3's own predict and critics."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import MultiCALFModule, MultiCALFTransform, TwinQValue
from torchrl_multicalf.agents import from_sb3
from torchrl_multicalf.envs import make_gym_env

ROOT = Path(__file__).resolve().parents[2]
CLASSES = {"td3": TD3, "sac": SAC, "ddpg": DDPG, "ppo": PPO, "a2c": A2C}
OFF_POLICY = {"learning_starts": 100, "train_freq": (50, "step"), "gradient_steps": 10, "batch_size": 64}
KWARGS = {
    "td3": OFF_POLICY,
    "sac": OFF_POLICY,
    "ddpg": OFF_POLICY,
    "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 2},
    "a2c": {"n_steps": 16},
}
STEPS = 400  # off-policy 60 gradient steps, PPO 3 updates of 4 minibatches, A2C 25 updates: every weight has moved
TOL = {"rtol": 1e-6, "atol": 1e-6}
CASES = [
    pytest.param(algo, env_id, id=f"{algo}-{env_id}", marks=[pytest.mark.mujoco] if env_id == "Hopper-v5" else [])
    for env_id in ("Pendulum-v1", "Hopper-v5")
    for algo in CLASSES
]


def train(algo, env, *, steps=STEPS):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = CLASSES[algo](
            "MlpPolicy", env, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu", **KWARGS[algo]
        )
        initial = {k: v.clone() for k, v in model.policy.state_dict().items()}
        model.learn(steps)
        # the conversions are compared on trained weights, not on SB3's initialisation (where e.g. a critic's
        # output layer or a log std could hide a wrong mapping)
        trained = model.policy.state_dict()
        unmoved = [k for k, v in initial.items() if v.is_floating_point() and torch.equal(v, trained[k])]
        assert unmoved == [], f"{algo}: not trained: {unmoved}"
        return model
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained():
    cache: dict = {}

    def get(algo, env_id):
        if (algo, env_id) not in cache:
            cache[algo, env_id] = train(algo, env_id)
        return cache[algo, env_id]

    return get


def observations(env_id, n=300, seed=0):
    """``n`` observations from random-action episodes, then a quarter more scaled off the data (x4)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    data = np.stack(out)
    return np.concatenate([data, 4.0 * data[: n // 4]]).astype(env.observation_space.dtype)


def run(actor, value, obs, exploration=ExplorationType.DETERMINISTIC):
    obs = torch.as_tensor(obs)
    with set_exploration_type(exploration), torch.no_grad():
        return value(actor(TensorDict(observation=obs, batch_size=obs.shape[:-1])))


def sb3_value(model, obs, reduce="min"):
    """SB3's critic at SB3's own deterministic action (in the critic's [-1, 1] space), or predict_values."""
    obs_t, _ = model.policy.obs_to_tensor(obs)
    with torch.no_grad():
        if isinstance(model, (PPO, A2C)):
            return model.policy.predict_values(obs_t)
        action = model.actor(obs_t, deterministic=True) if isinstance(model, SAC) else model.actor(obs_t)
        if isinstance(model, DDPG):
            return model.critic.q1_forward(obs_t, action)
        q = torch.cat(model.critic(obs_t, action), dim=1)
        return {"min": q.amin(1, keepdim=True), "mean": q.mean(1, keepdim=True), "max": q.amax(1, keepdim=True)}[reduce]


def value_key(algo):
    return "state_value" if algo in ("ppo", "a2c") else "state_action_value"


class TestFromSB3:
    @pytest.mark.parametrize(("algo", "env_id"), CASES)
    def test_actor_matches_predict(self, trained, algo, env_id):
        model = trained(algo, env_id)
        obs = observations(env_id)
        expected, _ = model.predict(obs, deterministic=True)
        td = run(*from_sb3(model), obs)
        assert td["action"].dtype == torch.float32 and len(obs) == 375
        torch.testing.assert_close(td["action"], torch.from_numpy(expected), **TOL)

    @pytest.mark.parametrize(("algo", "env_id"), CASES)
    def test_value_matches_critic(self, trained, algo, env_id):
        model = trained(algo, env_id)
        obs = observations(env_id)
        actor, value = from_sb3(model)
        assert value.out_keys == [value_key(algo)]
        torch.testing.assert_close(run(actor, value, obs)[value_key(algo)], sb3_value(model, obs), **TOL)

    @pytest.mark.parametrize("algo", ["td3", "sac"])
    @pytest.mark.parametrize("reduce", ["min", "mean", "max"])
    def test_twin_critics_reduce(self, trained, algo, reduce):
        model = trained(algo, "Pendulum-v1")
        obs = observations("Pendulum-v1")
        actor, value = from_sb3(model, reduce=reduce)
        assert isinstance(value, TwinQValue) and len(value.qvalue_networks) == 2 and value.reduce == reduce
        torch.testing.assert_close(run(actor, value, obs)["state_action_value"], sb3_value(model, obs, reduce), **TOL)

    def test_ddpg_uses_first_critic(self, trained):
        _, value = from_sb3(trained("ddpg", "Pendulum-v1"))
        assert isinstance(value, TwinQValue) and len(value.qvalue_networks) == 1

    @pytest.mark.parametrize("algo", ["sac", "ppo", "a2c"])
    def test_random_exploration_samples_as_predict(self, trained, algo):
        model = trained(algo, "Pendulum-v1")
        obs = observations("Pendulum-v1")
        actor, value = from_sb3(model)
        torch.manual_seed(1)
        ours = run(actor, value, obs, ExplorationType.RANDOM)["action"]
        torch.manual_seed(1)
        expected, _ = model.predict(obs, deterministic=False)
        torch.testing.assert_close(ours, torch.from_numpy(expected), **TOL)
        assert not torch.allclose(ours, run(actor, value, obs)["action"])  # sampled, not the mean

    def test_td3_random_exploration_is_deterministic(self, trained):
        model = trained("td3", "Pendulum-v1")
        obs = observations("Pendulum-v1")
        actor, value = from_sb3(model)
        expected, _ = model.predict(obs, deterministic=False)  # SB3: no noise inside the policy either
        torch.testing.assert_close(run(actor, value, obs, ExplorationType.RANDOM)["action"], torch.from_numpy(expected))

    @pytest.mark.parametrize("algo", ["td3", "ppo"])
    def test_batch_shapes(self, trained, algo):
        model = trained(algo, "Pendulum-v1")
        obs = observations("Pendulum-v1")[:10]
        actor, value = from_sb3(model)
        flat = run(actor, value, obs)
        single = run(actor, value, obs[3])
        nested = run(actor, value, obs.reshape(2, 5, 3))
        assert single["action"].shape == (1,) and single[value_key(algo)].shape == (1,)
        assert nested["action"].shape == (2, 5, 1) and nested[value_key(algo)].shape == (2, 5, 1)
        torch.testing.assert_close(single["action"], flat["action"][3])
        torch.testing.assert_close(nested["action"].reshape(10, 1), flat["action"])
        torch.testing.assert_close(nested[value_key(algo)].reshape(10, 1), flat[value_key(algo)])

    def test_ppo_mean_outside_box_is_clipped(self, trained):
        model = trained("ppo", "Pendulum-v1")
        obs = observations("Pendulum-v1")
        actor, value = from_sb3(model)
        with torch.no_grad():
            actor.module.net.action_net.bias.add_(5.0)  # the branch's copy: the mean is now above +2
            model.policy.action_net.bias.add_(5.0)
        try:
            expected, _ = model.predict(obs, deterministic=True)
        finally:
            with torch.no_grad():
                model.policy.action_net.bias.sub_(5.0)
        ours = run(actor, value, obs)["action"]
        assert (ours == 2.0).float().mean() > 0.9  # clipped to Pendulum's bound
        torch.testing.assert_close(ours, torch.from_numpy(expected), **TOL)

    def test_branch_holds_a_copy(self, trained):
        model = trained("td3", "Pendulum-v1")
        obs = observations("Pendulum-v1")
        actor, value = from_sb3(model)
        assert not actor.training and not value.training
        before = run(actor, value, obs)
        shared = {p.data_ptr() for p in model.policy.parameters()} & {p.data_ptr() for p in actor.parameters()}
        assert not shared
        with torch.no_grad():
            for p in model.actor.parameters():
                p.add_(1.0)
        try:
            after = run(actor, value, obs)  # training the model further leaves the branch as it was
        finally:
            with torch.no_grad():
                for p in model.actor.parameters():
                    p.sub_(1.0)
        torch.testing.assert_close(after["action"], before["action"], rtol=0, atol=0)

    def test_zip_is_loaded_with_model_load(self, trained, tmp_path):
        model = trained("td3", "Pendulum-v1")
        obs = observations("Pendulum-v1")
        model.save(tmp_path / "td3.zip")
        expected, _ = model.predict(obs, deterministic=True)
        from_path = run(*from_sb3(tmp_path / "td3.zip", algo="td3"), obs)
        from_str = run(*from_sb3(str(tmp_path / "td3.zip"), algo="td3"), obs)
        loaded = run(*from_sb3(TD3.load(tmp_path / "td3.zip", device="cpu")), obs)
        for td in (from_path, from_str, loaded):
            torch.testing.assert_close(td["action"], torch.from_numpy(expected), **TOL)
            torch.testing.assert_close(td["state_action_value"], sb3_value(model, obs), **TOL)

    @pytest.mark.parametrize("algo", ["td3", "ppo"])
    def test_vec_normalize(self, algo, tmp_path):
        venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), clip_obs=1.5)
        model = train(algo, venv, steps=2000)
        venv.save(tmp_path / "vecnormalize.pkl")
        obs = observations("Pendulum-v1")
        normalized = venv.normalize_obs(obs)
        assert np.abs(normalized).max() == pytest.approx(1.5)  # the clip is exercised
        expected, _ = model.predict(normalized, deterministic=True)
        for stats in (venv, tmp_path / "vecnormalize.pkl"):
            actor, value = from_sb3(model, vec_normalize=stats)
            assert isinstance(actor, TensorDictSequential)
            assert actor.in_keys == ["observation"] and "observation" in value.in_keys  # both read the raw one
            assert "observation_normalized" not in value.in_keys
            td = run(actor, value, obs)
            torch.testing.assert_close(td["action"], torch.from_numpy(expected), **TOL)
            torch.testing.assert_close(td[value_key(algo)], sb3_value(model, normalized), rtol=1e-5, atol=1e-5)
        plain = run(*from_sb3(model), obs)["action"]  # without the statistics the branch is wrong: not a no-op
        assert not torch.allclose(plain, torch.from_numpy(expected))

    def test_vec_normalize_without_norm_obs(self, trained):
        model = trained("td3", "Pendulum-v1")
        venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_obs=False)
        actor, value = from_sb3(model, vec_normalize=venv)
        # only rewards were normalised: nothing to apply, so both are the plain branch, without a normaliser step
        assert type(actor) is TensorDictModule and type(value) is TwinQValue
        assert actor.in_keys == ["observation"] and actor.out_keys == ["action"]
        assert value.in_keys == ["action", "observation"] and value.out_keys == ["state_action_value"]
        obs = observations("Pendulum-v1")
        td = run(actor, value, obs)
        assert set(td.keys()) == {"observation", "action", "state_action_value"}  # no "observation_normalized"
        expected, _ = model.predict(obs, deterministic=True)  # on the raw observations
        torch.testing.assert_close(td["action"], torch.from_numpy(expected), **TOL)
        torch.testing.assert_close(td["state_action_value"], sb3_value(model, obs), **TOL)

    def test_matching_specs_accepted(self, trained):
        env = make_gym_env("Pendulum-v1", num_envs=2)
        actor, value = from_sb3(
            trained("td3", "Pendulum-v1"), observation_spec=env.observation_spec, action_spec=env.action_spec
        )
        assert actor.out_keys == ["action"] and value.out_keys == ["state_action_value"]

    def test_in_multicalf_module(self, trained):
        td3, ppo = trained("td3", "Pendulum-v1"), trained("ppo", "Pendulum-v1")
        policy = MultiCALFModule(*from_sb3(td3), *from_sb3(ppo), seed=0)
        env = make_gym_env("Pendulum-v1", num_envs=2, seed=0, extra_transforms=[policy.make_tensordict_primer()])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            ro = env.rollout(6, policy, break_when_any_done=False)
        env.close()
        obs = ro["observation"].reshape(-1, 3).numpy()
        base, alt = td3.predict(obs, deterministic=True)[0], ppo.predict(obs, deterministic=True)[0]
        torch.testing.assert_close(ro["multicalf", "action_base"].reshape(-1, 1), torch.from_numpy(base), **TOL)
        torch.testing.assert_close(ro["multicalf", "action_alt"].reshape(-1, 1), torch.from_numpy(alt), **TOL)
        torch.testing.assert_close(ro["multicalf", "value_base"].reshape(-1, 1), sb3_value(td3, obs), **TOL)
        torch.testing.assert_close(ro["multicalf", "value_alt"].reshape(-1, 1), sb3_value(ppo, obs), **TOL)

    def test_in_multicalf_transform(self, trained):
        td3, sac = trained("td3", "Pendulum-v1"), trained("sac", "Pendulum-v1")
        base_actor, base_value = from_sb3(td3)
        transform = MultiCALFTransform(from_sb3(sac)[0], base_value, from_sb3(sac, reduce="mean")[1], seed=0)
        env = make_gym_env("Pendulum-v1", num_envs=2, seed=0, extra_transforms=[transform])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            ro = env.rollout(6, base_actor, break_when_any_done=False)
        env.close()
        obs = ro["observation"].reshape(-1, 3).numpy()
        torch.testing.assert_close(
            ro["next", "multicalf", "action_base"].reshape(-1, 1), torch.from_numpy(td3.predict(obs, True)[0]), **TOL
        )
        torch.testing.assert_close(ro["next", "multicalf", "value_base"].reshape(-1, 1), sb3_value(td3, obs), **TOL)
        torch.testing.assert_close(
            ro["next", "multicalf", "value_alt"].reshape(-1, 1), sb3_value(sac, obs, "mean"), **TOL
        )


class TestFromSB3Errors:
    def test_wrong_observation_shape(self, trained):
        with pytest.raises(ValueError, match=r"observations of shape \(3,\), but observation_spec has shape \(11,\)"):
            from_sb3(trained("td3", "Pendulum-v1"), observation_spec=Unbounded(shape=(11,)))

    def test_wrong_observation_shape_in_composite(self, trained):
        spec = Composite(observation=Unbounded(shape=(4, 11)), shape=(4,))
        with pytest.raises(ValueError, match=r"shape \(3,\), but observation_spec has shape \(4, 11\)"):
            from_sb3(trained("ppo", "Pendulum-v1"), observation_spec=spec)

    def test_composite_without_observation_key(self, trained):
        with pytest.raises(ValueError, match="observation_spec has no entry 'pixels'"):
            from_sb3(
                trained("td3", "Pendulum-v1"),
                observation_spec=Composite(observation=Unbounded(shape=(3,))),
                observation_key="pixels",
            )

    def test_wrong_action_shape(self, trained):
        with pytest.raises(ValueError, match=r"actions of shape \(1,\), but action_spec has shape \(3,\)"):
            from_sb3(trained("sac", "Pendulum-v1"), action_spec=Bounded(-1.0, 1.0, shape=(3,)))

    def test_wrong_action_bounds(self, trained):
        with pytest.raises(ValueError, match=r"low=\[-1.0\], high=\[1.0\]\) differ .* \(low=\[-2.0\], high=\[2.0\]\)"):
            from_sb3(trained("td3", "Pendulum-v1"), action_spec=Bounded(-1.0, 1.0, shape=(1,)))

    def test_unsupported_model_class(self):
        dqn = DQN("MlpPolicy", "CartPole-v1", device="cpu")
        with pytest.raises(TypeError, match=r"TD3, SAC, DDPG, PPO or A2C .*got stable_baselines3.dqn.dqn.DQN"):
            from_sb3(dqn)
        with pytest.raises(TypeError, match="got builtins.object"):
            from_sb3(object())

    def test_discrete_action_space(self):
        with pytest.raises(
            ValueError, match=r"flat \(1-D\) Box action space; the model's action_space is Discrete\(2\)"
        ):
            from_sb3(PPO("MlpPolicy", "CartPole-v1", device="cpu"))

    def test_observation_space_not_flat(self):
        class Grid(gym.Env):
            observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2, 2))
            action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,))

            def reset(self, *, seed=None, options=None):
                return np.zeros((2, 2), dtype=np.float32), {}

            def step(self, action):
                return np.zeros((2, 2), dtype=np.float32), 0.0, False, False, {}

        with pytest.raises(ValueError, match=r"flat \(1-D\) Box observation space; .*Box\(-1.0, 1.0, \(2, 2\)"):
            from_sb3(TD3("MlpPolicy", Grid(), device="cpu"))

    def test_vec_normalize_for_another_env(self, trained):
        venv = VecNormalize(DummyVecEnv([lambda: gym.make("MountainCarContinuous-v0")]))
        with pytest.raises(ValueError, match=r"observations of shape \(2,\), but the model reads .* shape \(3,\)"):
            from_sb3(trained("td3", "Pendulum-v1"), vec_normalize=venv)

    def test_vec_normalize_wrong_type(self, trained):
        with pytest.raises(TypeError, match="vec_normalize must be a stable_baselines3 VecNormalize.*got dict"):
            from_sb3(trained("td3", "Pendulum-v1"), vec_normalize={"mean": 0.0})

    def test_reduce_median(self, trained):
        with pytest.raises(ValueError, match=r"reduce must be one of \('min', 'mean', 'max'\) or None; got 'median'"):
            from_sb3(trained("td3", "Pendulum-v1"), reduce="median")

    @pytest.mark.parametrize(("algo", "what"), [("ppo", "policy.predict_values"), ("ddpg", "its first critic")])
    def test_reduce_without_twin_critics(self, trained, algo, what):
        with pytest.raises(ValueError, match=f"a {algo.upper()} model's value is {what}, so leave reduce unset"):
            from_sb3(trained(algo, "Pendulum-v1"), reduce="max")

    def test_path_without_algo(self, tmp_path):
        with pytest.raises(ValueError, match="algo is needed to load .*td3.zip"):
            from_sb3(tmp_path / "td3.zip")

    def test_unknown_algo(self, tmp_path):
        with pytest.raises(ValueError, match=r"algo must be one of .*; got 'dqn'"):
            from_sb3(tmp_path / "dqn.zip", algo="dqn")

    def test_algo_does_not_match_model(self, trained):
        with pytest.raises(ValueError, match=r"algo='sac' was given, but the model is a DDPG \('ddpg'\)"):
            from_sb3(trained("ddpg", "Pendulum-v1"), algo="sac")


def test_core_imports_without_sb3():
    code = (
        "import sys\n"
        "sys.modules['stable_baselines3'] = None\n"
        "import torchrl_multicalf, torchrl_multicalf.agents\n"
        "from torchrl_multicalf.agents import from_sb3\n"
        "try:\n"
        "    from_sb3(object())\n"
        "except ImportError as err:\n"
        "    print(err)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    assert "from_sb3 needs Stable-Baselines3" in out.stdout
    assert "pip install torchrl-multicalf[sb3]" in out.stdout


def test_seeded_coins_do_not_depend_on_the_critics_batch_arithmetic():
    # the shipped Pendulum Low SB3 critic on the 100 published start states: its values at batch 1 and at batch 100
    # differ in the last bits, and it is nearly flat (88 distinct float32 values for 100 states). The coins are
    # keyed by the observation, so they are the same at either batch size, and distinct per start state
    from torchrl_multicalf import GeometricRelax
    from torchrl_multicalf.agents import shipped_checkpoint
    from torchrl_multicalf.controllers import EnergySwingUpController
    from torchrl_multicalf.testing import LinearValue

    actor, value = from_sb3(shipped_checkpoint("control_tasks/pendulum/ppo_low_18000_steps.zip"), algo="ppo")
    env = gym.make("Pendulum-v1")
    seeds = [20260801 + i for i in range(30)] + [20260831 + i for i in range(70)]
    obs = torch.from_numpy(np.stack([env.reset(seed=s)[0] for s in seeds]).astype(np.float32))
    alt_value = LinearValue([0.0, 0.0, 0.0], bias=-100.0)
    policy = MultiCALFModule(
        actor, value, EnergySwingUpController(), alt_value, relax=GeometricRelax(1.0, 0.95), seed=0
    )

    def first_step(o):
        n = o.shape[0]
        td = TensorDict(
            observation=o,
            is_init=torch.ones(n, 1, dtype=torch.bool),
            multicalf=policy.rule.zero_state(torch.Size([n])),
            batch_size=[n],
        )
        out = policy(td)
        return out["multicalf", "uniform"], out["multicalf", "value_base"]

    coins, values = first_step(obs)
    one_by_one = [first_step(obs[i : i + 1]) for i in range(100)]
    assert torch.equal(torch.cat([c for c, _ in one_by_one]), coins)
    assert not torch.equal(torch.cat([v for _, v in one_by_one]), values)  # the critic's arithmetic moved
    assert len(set(values.flatten().tolist())) == 88 and len(set(coins.flatten().tolist())) == 100
