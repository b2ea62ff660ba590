"""Guarded TD3 training (conf/td3_guarded.yaml): the guard acts with the current weights, resets per env, and the
replay buffer holds what was executed."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.envs import Compose, ExplorationType, InitTracker, SerialEnv, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule, TwinQValue
from torchrl_multicalf.agents import load_td3, make_td3_actor, make_td3_exploration, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

SPEC = Bounded(-1.0, 1.0, shape=(1,))


def guarded_td3(obs_dim=2):
    torch.manual_seed(0)
    actor = make_td3_actor(obs_dim, SPEC, hidden_sizes=(16,))
    loss, _ = make_td3_loss(actor, make_td3_qvalue(obs_dim, 1, hidden_sizes=(16,)), SPEC)
    explore = make_td3_exploration(actor, SPEC, sigma=0.1)
    value = TwinQValue.from_td3_loss(loss, live=True)
    alt = (ConstantActor([-0.5]), LinearValue([0.1, 0.0], bias=1.0))
    policy = MultiCALFModule(explore, value, *alt, relax=GeometricRelax(0.8, 0.99), seed=0)
    return actor, loss, policy


def batch(obs_dim=2, n=32):
    nxt = TensorDict(
        observation=torch.randn(n, obs_dim),
        reward=torch.randn(n, 1),
        done=torch.zeros(n, 1, dtype=torch.bool),
        terminated=torch.zeros(n, 1, dtype=torch.bool),
    )
    return TensorDict(observation=torch.randn(n, obs_dim), action=torch.rand(n, 1) * 2 - 1, next=nxt, batch_size=[n])


def test_the_guard_acts_with_the_current_weights():
    actor, loss, policy = guarded_td3()
    env = TransformedEnv(MockEnv([50]), Compose(InitTracker(), policy.make_tensordict_primer()))
    td = env.reset()

    def step():
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            out = policy(td.clone())
        return out["multicalf", "action_base"], out["multicalf", "value_base"]

    a0, v0 = step()
    params = [*loss.actor_network_params.flatten_keys().values(), *loss.qvalue_network_params.flatten_keys().values()]
    opt = torch.optim.Adam(params, lr=0.05)
    for _ in range(3):
        data = batch()
        (loss.value_loss(data)[0] + loss.actor_loss(data)[0]).backward()
        opt.step()
        opt.zero_grad()
    a1, v1 = step()
    with torch.no_grad():
        fresh = actor(td.clone())["action"]
        q = TwinQValue.from_td3_loss(loss)(td.clone().set("action", fresh))["state_action_value"]
    assert not torch.equal(a0, a1) and not torch.equal(v0, v1)
    torch.testing.assert_close(a1, fresh, rtol=0, atol=0)
    torch.testing.assert_close(v1, q, rtol=0, atol=0)


def test_state_resets_per_env_during_collection():
    _, _, policy = guarded_td3()
    env = SerialEnv(2, [lambda: MockEnv([3]), lambda: MockEnv([5])])
    env = TransformedEnv(env, Compose(InitTracker(), policy.make_tensordict_primer()))
    collector = Collector(env, policy, frames_per_batch=16, total_frames=48, auto_register_policy_transforms=False)
    seen = 0
    for data in collector:
        is_init = data["is_init"].squeeze(-1)
        step = data["multicalf", "step"].squeeze(-1)
        assert (step[is_init] == 0).all() and (step[~is_init] > 0).all()
        # Algorithm 1 restarts v† at V(S_0) per env: no update at the first step (improvement 0 < nu)
        torch.testing.assert_close(
            data["next", "multicalf", "v_dagger_base"][is_init], data["multicalf", "value_base"][is_init]
        )
        # each env's own episode length: env 0 restarts every 3 steps, env 1 every 5
        assert step[0].max() == 2 and step[1].max() == 4
        seen += int(is_init.sum())
    collector.shutdown()
    assert seen >= 10


@pytest.mark.parametrize("mode", ["module", "transform"])
def test_replay_holds_the_executed_action(tmp_path, script_runner, mode):
    script_runner(
        "train_td3.py",
        "--config-name",
        "td3_guarded",
        "collector.total_frames=400",
        "collector.init_random_frames=200",
        "logger.eval_interval=400",
        "checkpoint.interval=400",
        "checkpoint.save_buffer=true",
        "optim.compile_update=false",  # what the replay holds does not depend on it (compiled: test_train_compiled)
        f"multicalf.mode={mode}",
        f"hydra.run.dir={tmp_path}",
    )
    ckpt = torch.load(tmp_path / "td3.pt", weights_only=True)
    replay = ckpt["train_state"]["replay"]
    data = TensorDict(replay["data"], batch_size=[replay["len"]])
    diag = data["multicalf"] if mode == "module" else data["next", "multicalf"]
    use_base = diag["use_base"]
    assert replay["len"] == 400 and use_base.any() and not use_base.all()
    executed = torch.where(use_base, diag["action_base"], diag["action_alt"])
    torch.testing.assert_close(data["action"], executed, rtol=0, atol=0)
    base_actions = (tmp_path / "td3_Pendulum-v1" / "scalars" / "train" / "base_actions.csv").read_text().split()
    assert [int(r.split(",")[0]) for r in base_actions] == [200, 400]
    actor, _ = load_td3(tmp_path / "td3.pt", env_id="Pendulum-v1")  # the trained actor, usable alone
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert actor(TensorDict(observation=torch.zeros(1, 3), batch_size=[1]))["action"].shape == (1, 1)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["env.name=Hopper-v5"],
            "multicalf.alternative: the guarded training supports {'energy_swing_up': 'Pendulum-v1', 'lqr': "
            "'LinearSystem'} (alternative: env.name); got alternative='energy_swing_up' on env.name='Hopper-v5'.",
        ),
        (["multicalf.alternative=lqr"], "got alternative='lqr' on env.name='Pendulum-v1'."),
        (
            ["env.bookkeeping=false"],  # the lean training env has no is_init for the guard
            "a config with a multicalf block needs env.bookkeeping=true: Multi-CALF and the goal transforms read "
            "InitTracker's is_init on the training env.",
        ),
        (["env.bookkeeping=no"], "env.bookkeeping must be true or false; got 'no'."),
    ],
)
def test_refused_guard_settings(tmp_path, overrides, message):
    from .conftest import script_error

    overrides = ["--config-name", "td3_guarded", *overrides, "collector.total_frames=10", f"hydra.run.dir={tmp_path}"]
    assert message in script_error("train_td3.py", *overrides)


@pytest.mark.parametrize("mode", ["module", "transform", "plain"])
def test_linear_system_logs_the_worst_distance(tmp_path, script_runner, mode):
    # conf/td3_guarded_linear.yaml: the double integrator with the LQR alternative, 3 episodes of 100 steps
    guard = ["multicalf.enabled=false"] if mode == "plain" else [f"multicalf.mode={mode}"]
    script_runner(
        "train_td3.py",
        "--config-name",
        "td3_guarded_linear",
        "collector.total_frames=300",
        "collector.init_random_frames=200",
        "logger.eval_interval=300",
        "checkpoint.save_buffer=true",
        "optim.compile_update=false",
        *guard,
        f"hydra.run.dir={tmp_path}",
    )
    logs = tmp_path / "td3_LinearSystem" / "scalars" / "train"

    def column(name):
        return [float(r.split(",")[1]) for r in (logs / name).read_text().split()]

    ckpt = torch.load(tmp_path / "td3.pt", weights_only=True)
    replay = ckpt["train_state"]["replay"]
    data = TensorDict(replay["data"], batch_size=[replay["len"]])
    # one episode per batch: the logged worst distance is the episode's largest d_G, initial state included
    d = torch.cat([data["goal_distance"].view(3, 100), data["next", "goal_distance"].view(3, 100)], 1)
    torch.testing.assert_close(torch.tensor(column("worst_distance.csv")), d.amax(1), rtol=1e-6, atol=0)
    assert column("worst_distance_max.csv") == column("worst_distance.csv")
    assert data["next", "step_count"].view(3, 100)[:, -1].tolist() == [100, 100, 100]
    if mode == "plain":
        assert not (logs / "base_actions.csv").exists()
        return
    diag = data["multicalf"] if mode == "module" else data["next", "multicalf"]
    executed = torch.where(diag["use_base"], diag["action_base"], diag["action_alt"])
    torch.testing.assert_close(data["action"], executed, rtol=0, atol=0)
    # the LQR alternative acts where the base does not: u = -K x at the executed state
    alt = ~diag["use_base"].squeeze(-1)
    assert alt.any()
    K = torch.tensor([[2.5857, 3.4434]])
    torch.testing.assert_close(diag["action_alt"][alt], -data["observation"][alt] @ K.T, rtol=1e-4, atol=1e-4)
    assert column("base_actions.csv") == diag["use_base"].view(3, 100).sum(1).double().tolist()
