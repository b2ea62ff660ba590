"""TensorProgram replays module trees on tensors exactly, and declines what it cannot replay."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import (
    InteractionType,
    NormalParamExtractor,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
    set_interaction_type,
)
from torchrl.data import Bounded
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type
from torchrl.modules import Delta, IndependentNormal, ProbabilisticActor, TanhDelta, TanhNormal, TruncatedNormal

from torchrl_multicalf import GeometricRelax, MultiCALFModule, MultiCALFTransform
from torchrl_multicalf.agents import make_ppo_actor, make_ppo_value
from torchrl_multicalf.agents.loaders import load_ppo, load_td3, load_value
from torchrl_multicalf.keys import state_specs
from torchrl_multicalf.modules.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.modules.lqr import LQRController, QuadraticValue
from torchrl_multicalf.modules.tensor_program import TensorProgram, UnsupportedModule
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
DETERMINISTIC = set_exploration_type(ExplorationType.DETERMINISTIC)


def branches():
    td3 = load_td3(CHECKPOINTS / "hopper-v5" / "td3.pt")
    ppo = load_ppo(CHECKPOINTS / "hopper-v5" / "ppo.pt")
    pendulum_td3 = load_td3(CHECKPOINTS / "pendulum-v1" / "td3.pt", reduce="mean")
    energy = (EnergySwingUpController(), load_value(CHECKPOINTS / "pendulum-v1" / "energy_value.pt"))
    lqr = (LQRController(torch.tensor([[1.0, 2.0]])), QuadraticValue(torch.eye(2)))
    mock = (ConstantActor([0.5]), LinearValue([1.0, 2.0], in_keys=["action", "observation"]))
    return {
        "td3 hopper": (td3, 11, "state_action_value"),
        "ppo hopper": (ppo, 11, "state_value"),
        "td3 pendulum (torque bound 2)": (pendulum_td3, 3, "state_action_value"),
        "energy controller": (energy, 3, "state_value"),
        "lqr": (lqr, 2, "state_value"),
        "mock": (mock, 1, "state_value"),
    }


@pytest.mark.parametrize("name", list(branches()))
def test_program_matches_the_modules_exactly(name):
    (actor, value), obs_dim, value_key = branches()[name]
    program = TensorProgram.compile(actor, value)
    assert program.in_keys == ["observation"]
    torch.manual_seed(0)
    obs = torch.cat([torch.randn(64, obs_dim), 30 * torch.randn(64, obs_dim), torch.zeros(1, obs_dim)])
    with DETERMINISTIC, torch.no_grad():
        expected = value(actor(TensorDict(observation=obs, batch_size=[129])))
        out = program({"observation": obs})
    assert torch.equal(out["action"], expected["action"])
    assert torch.equal(out[value_key], expected[value_key])


def test_tanh_normal_shortcut_is_used_only_where_it_is_exact():
    ppo_actor, _ = load_ppo(CHECKPOINTS / "hopper-v5" / "ppo.pt")
    kinds = [type(fn).__name__ for fn, _, _ in TensorProgram.compile(ppo_actor).steps]
    assert "_TanhNormalDeterministic" in kinds
    # tanh_loc=True changes loc before the tanh: the general distribution step runs instead, still exact
    spec = Bounded(-2.0, 3.0, shape=(2,))
    actor = make_ppo_actor(4, spec, hidden_sizes=(8,))
    actor.module[-1].distribution_kwargs["tanh_loc"] = True
    kinds = [type(fn).__name__ for fn, _, _ in TensorProgram.compile(actor).steps]
    assert "_TanhNormalDeterministic" not in kinds and "_DistributionStep" in kinds
    obs = 5 * torch.randn(16, 4)
    with DETERMINISTIC, torch.no_grad():
        assert torch.equal(
            TensorProgram.compile(actor)({"observation": obs})["action"],
            actor(TensorDict(observation=obs, batch_size=[16]))["action"],
        )


def test_random_exploration_is_left_to_the_modules():
    actor = make_ppo_actor(4, Bounded(-1.0, 1.0, shape=(2,)), hidden_sizes=(8,))
    program = TensorProgram.compile(actor, make_ppo_value(4, hidden_sizes=(8,)))
    with set_exploration_type(ExplorationType.RANDOM):
        assert program.try_call({"observation": torch.zeros(3, 4)}) is None
        with pytest.raises(RuntimeError, match="a distribution would sample"):
            program({"observation": torch.zeros(3, 4)})


class _Doubled(LQRController):
    """Overrides forward only: the inherited tensor_forward would be wrong for it."""

    def forward(self, tensordict):
        tensordict.set("action", -2 * (tensordict.get("observation") @ self.K.T))
        return tensordict


class _NoTwin(TensorDictModuleBase):
    in_keys, out_keys = ["observation"], ["action"]

    def forward(self, tensordict):
        return tensordict.set("action", tensordict.get("observation"))


def _hooked():
    actor = ConstantActor([1.0])
    actor.register_forward_hook(lambda module, args, out: out)
    return actor


@pytest.mark.parametrize(
    "module, reason",
    [
        (_Doubled(torch.ones(1, 2)), "_Doubled overrides forward but not tensor_forward"),
        (_NoTwin(), "_NoTwin has no tensor-level equivalent (define tensor_forward(*inputs))"),
        (_hooked(), "ConstantActor has forward hooks"),
        (
            TensorDictSequential(ConstantActor([1.0]), partial_tolerant=True),
            "TensorDictSequential with partial_tolerant=True",
        ),
        (
            TensorDictModule(lambda x: x, in_keys={"x": "observation"}, out_keys=["action"]),
            "TensorDictModule with keyword inputs or a method",
        ),
    ],
)
def test_declines_with_the_reason(module, reason):
    with pytest.raises(UnsupportedModule) as err:
        TensorProgram.compile(module)
    assert str(err.value) == reason
    policy = MultiCALFModule(module, LinearValue([0.0, 0.0]), ConstantActor([-1.0]), LinearValue([0.0, 0.0]))
    assert policy.fast_path == {"base": False, "alt": True}
    assert policy.fast_path_declined == {"base": reason}


def hopper_policy(**kw):
    return MultiCALFModule(
        *load_td3(CHECKPOINTS / "hopper-v5" / "td3.pt"),
        *load_ppo(CHECKPOINTS / "hopper-v5" / "ppo.pt"),
        relax=GeometricRelax(0.8, 0.9),
        generator=torch.Generator().manual_seed(0),
        **kw,
    )


def hopper_input(batch=32):
    torch.manual_seed(1)
    state = TensorDict({k: s.zero().expand(batch, 1).clone() for k, s in state_specs().items()}, batch_size=[batch])
    return TensorDict(
        observation=3 * torch.randn(batch, 11),
        is_init=torch.rand(batch, 1) < 0.5,
        multicalf=state,
        batch_size=[batch],
    )


def test_module_fast_and_slow_paths_write_the_same_tensordict():
    fast, slow = hopper_policy(), hopper_policy(fast_path=False)
    assert fast.fast_path == {"base": True, "alt": True} and fast.fast_path_declined == {}
    assert slow.fast_path == {"base": False, "alt": False}
    td = hopper_input()
    with DETERMINISTIC, torch.no_grad():
        a, b = fast(td.clone()), slow(td.clone())
    assert sorted(a.keys(True, True), key=str) == sorted(b.keys(True, True), key=str)
    assert (a == b).all()
    assert fast.fast_path_fallbacks == 0


def test_module_falls_back_under_random_exploration_and_counts_it():
    fast, slow = hopper_policy(), hopper_policy(fast_path=False)
    td = hopper_input()
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        torch.manual_seed(5)
        a = fast(td.clone())
        torch.manual_seed(5)
        b = slow(td.clone())
    assert (a == b).all()
    assert fast.fast_path_fallbacks == 1  # the PPO branch sampled through its modules; TD3's has no sampling


def test_programs_follow_dtype_moves_and_survive_pickling():
    fast, slow = hopper_policy().double(), hopper_policy(fast_path=False).double()
    again = pickle.loads(pickle.dumps(fast))  # before any call: the same coins as the others
    assert again.fast_path == {"base": True, "alt": True}
    td = hopper_input().apply(lambda t: t.double() if t.is_floating_point() else t)
    with DETERMINISTIC, torch.no_grad():
        a, b = fast(td.clone()), slow(td.clone())
        assert a["action"].dtype == torch.float64
        assert (a == b).all()
        assert (again(td.clone()) == b).all()


def test_transform_fast_and_slow_paths_roll_out_the_same():
    def rollout(fast_path):
        transform = MultiCALFTransform(
            ConstantActor([-1.0]),
            LinearValue([0.5, 0.3, 0.1], in_keys=["action", "observation"]),
            LinearValue([0.2, -0.1], bias=1.0),
            relax=GeometricRelax(0.9, 0.8),
            generator=torch.Generator().manual_seed(0),
            fast_path=fast_path,
        )
        env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), transform))
        return transform, env.rollout(8, ConstantActor([1.0]), break_when_any_done=False)

    (fast, a), (slow, b) = rollout(True), rollout(False)
    assert fast.fast_path_declined == {} and slow.fast_path_declined == {
        "base": "fast_path=False",
        "alt": "fast_path=False",
    }
    assert (a == b).all()
    assert a["multicalf", "use_base"].any() and not a["multicalf", "use_base"].all()  # both policies acted


def test_probabilistic_actor_with_its_own_distribution_is_exact():
    # a TanhNormal actor built by hand (not this package's builder): the shortcut applies and matches
    net = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["observation"], out_keys=["loc"])
    scale = TensorDictModule(lambda loc: torch.ones_like(loc), in_keys=["loc"], out_keys=["scale"])
    actor = ProbabilisticActor(
        TensorDictSequential(net, scale),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": torch.tensor([-0.5, 0.0]), "high": torch.tensor([0.5, 4.0])},
    )
    obs = 10 * torch.randn(20, 3)
    with DETERMINISTIC, torch.no_grad():
        expected = actor(TensorDict(observation=obs, batch_size=[20]))["action"]
        assert torch.equal(TensorProgram.compile(actor)({"observation": obs})["action"], expected)


class _CustomSequential(TensorDictSequential):
    def forward(self, tensordict):  # e.g. a wrapper that post-processes: the program must not skip this
        return super().forward(tensordict).set("action", torch.zeros((*tensordict.shape, 1)))


def test_declines_subclasses_that_override_forward():
    with pytest.raises(UnsupportedModule, match=r"_CustomSequential overrides forward \(_CustomSequential.forward\)"):
        TensorProgram.compile(_CustomSequential(ConstantActor([1.0])))


def test_module_returning_a_mapping_is_read_by_out_key():
    net = TensorDictModule(lambda obs: {"b": 2 * obs, "a": obs + 1}, in_keys=["observation"], out_keys=["a", "b"])
    obs = torch.tensor([[1.0], [2.0]])
    out = TensorProgram.compile(net)({"observation": obs})
    expected = net(TensorDict(observation=obs, batch_size=[2]))
    assert torch.equal(out["a"], expected["a"]) and torch.equal(out["b"], expected["b"])
    assert out["a"].tolist() == [[2.0], [3.0]]


def _actor(dist, kwargs, *, params=("loc", "scale")):
    spec = Bounded(-2.0, 3.0, shape=(2,))
    kwargs = {k: getattr(spec.space, k) if v is None else v for k, v in kwargs.items()}
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 2 * len(params)), *([NormalParamExtractor()] if len(params) == 2 else [])
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=list(params))
    return ProbabilisticActor(
        module, in_keys=list(params), spec=spec, distribution_class=dist, distribution_kwargs=kwargs
    )


ACTORS = {
    "TanhNormal": lambda: _actor(TanhNormal, {"low": None, "high": None}),
    "TanhNormal(tanh_loc=True)": lambda: _actor(TanhNormal, {"low": None, "high": None, "tanh_loc": True}),
    "IndependentNormal": lambda: _actor(IndependentNormal, {}),
    "TruncatedNormal": lambda: _actor(TruncatedNormal, {"low": None, "high": None}),
    "TanhDelta": lambda: _actor(TanhDelta, {"low": None, "high": None}, params=("param",)),
    "Delta": lambda: _actor(Delta, {}, params=("param",)),
}


@pytest.mark.parametrize("mode", [InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN])
@pytest.mark.parametrize("name", list(ACTORS))
def test_distributions_match_the_module_in_every_non_random_mode(name, mode):
    # MEAN of a TanhNormal has no closed form: TorchRL estimates it by sampling, and so does the program
    # (the same call, so the same draws); MODE of a TanhNormal is an error in both
    torch.manual_seed(0)
    actor = ACTORS[name]()
    program = TensorProgram.compile(actor)
    obs = 3 * torch.randn(50, 4)
    results = []
    for run in (
        lambda: actor(TensorDict(observation=obs, batch_size=[50]))["action"],
        lambda: program({"observation": obs})["action"],
    ):
        torch.manual_seed(1)
        with set_interaction_type(mode), torch.no_grad():
            try:
                results.append(run())
            except Exception as err:  # the two paths must fail the same way
                results.append(type(err))
    expected, got = results
    assert torch.equal(expected, got) if isinstance(expected, torch.Tensor) else expected is got
