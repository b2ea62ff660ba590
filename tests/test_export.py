"""export_policy: the exported step, reloaded in a process that imports only torch, replays the module."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import MultiCALFModule, export_policy
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.export import MultiCALFStepFunction
from torchrl_multicalf.keys import STATE_KEYS
from torchrl_multicalf.testing import ConstantActor, LinearValue

REPLAY = textwrap.dedent(
    """
    import sys
    import torch
    assert not any(m.startswith(("torchrl", "tensordict")) for m in sys.modules)
    step = torch.export.load(sys.argv[1]).module()
    data = torch.load(sys.argv[2])
    obs, is_init, uniform = data["observation"], data["is_init"], data["uniform"]
    state = [torch.zeros(obs.shape[0], 1, dtype=d) for d in data["dtypes"]]
    actions, use_base = [], []
    for t in range(obs.shape[1]):
        a, u, *state = step(obs[:, t], is_init[:, t], uniform[:, t], *state)
        actions.append(a)
        use_base.append(u)
    torch.save({"action": torch.stack(actions, 1), "use_base": torch.stack(use_base, 1),
                "modules": sorted(m for m in sys.modules if m.startswith(("torchrl", "tensordict")))}, sys.argv[3])
    """
)


@pytest.fixture(scope="module")
def hopper_rollout():
    torch.manual_seed(0)
    policy = MultiCALFModule(
        *load_td3("checkpoints/hopper-v5/td3.pt"), *load_ppo("checkpoints/hopper-v5/ppo.pt"), seed=3
    )
    env = make_gym_env(  # the vector env: the serial env's steps bit for bit, in less time
        "Hopper-v5", num_envs=2, extra_transforms=[policy.make_tensordict_primer()], seed=5, batch_mode="vector"
    )
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        ro = env.rollout(1000, policy, break_when_any_done=False)
    env.close()
    return policy, ro


def test_exported_step_replays_a_hopper_episode_in_a_torch_only_process(hopper_rollout, tmp_path):
    policy, ro = hopper_rollout
    assert ro["is_init"][:, 1:].any(), "the episode must contain resets"
    assert ro["multicalf", "use_base"].any() and not ro["multicalf", "use_base"].all()
    path = export_policy(policy, ro["observation"][:, 0], tmp_path / "step.pt2")
    data = {
        "observation": ro["observation"],
        "is_init": ro["is_init"],
        "uniform": ro["multicalf", "uniform"],
        "dtypes": [ro["next", "multicalf", name].dtype for name in STATE_KEYS],
    }
    torch.save(data, tmp_path / "inputs.pt")
    script = tmp_path / "replay.py"
    script.write_text(REPLAY)
    subprocess.run(
        [sys.executable, str(script), str(path), str(tmp_path / "inputs.pt"), str(tmp_path / "out.pt")],
        check=True,
        cwd=tmp_path,
    )
    out = torch.load(tmp_path / "out.pt")
    assert out["modules"] == []
    assert torch.equal(out["use_base"], ro["multicalf", "use_base"])
    torch.testing.assert_close(out["action"], ro["action"], rtol=0, atol=1e-5)


def test_aoti_package_matches_the_exported_program(hopper_rollout, tmp_path):
    from torch._inductor import aoti_load_package

    policy, ro = hopper_rollout
    obs = ro["observation"][:, 0]
    path = export_policy(policy, obs, tmp_path / "step.pt2", aoti_package_path=tmp_path / "step_aoti.pt2")
    program = torch.export.load(path).module()
    package = aoti_load_package(str(tmp_path / "step_aoti.pt2"))
    state = [torch.zeros(2, 1, dtype=ro["next", "multicalf", n].dtype) for n in STATE_KEYS]
    state_p = list(state)
    for t in range(20):
        inputs = tuple(x[:, t].contiguous() for x in (ro["observation"], ro["is_init"], ro["multicalf", "uniform"]))
        a, u, *state = program(*inputs, *state)
        a_p, u_p, *state_p = package(*inputs, *state_p)
        assert torch.equal(u, u_p)
        torch.testing.assert_close(a_p, a, rtol=0, atol=1e-5)
        for s, s_p in zip(state, state_p, strict=True):  # values of ~300: allow an ulp of fused arithmetic
            torch.testing.assert_close(s_p, s, rtol=1e-6, atol=1e-5)


def test_step_function_refuses_branches_reading_other_keys():
    policy = MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0]),
        ConstantActor([-1.0]),
        LinearValue([1.0, 0.0], in_keys=["other"]),
    )
    with pytest.raises(
        ValueError, match=r"read one observation entry 'observation'; these read \['observation', 'other'\]"
    ):
        MultiCALFStepFunction(policy)


def test_step_function_refuses_other_policies():
    with pytest.raises(TypeError, match="policy must be a MultiCALFModule; got ConstantActor"):
        MultiCALFStepFunction(ConstantActor([1.0]))


@pytest.mark.parametrize("comparator", ["relative", "same_critic"])
def test_k_candidates_export_replays_the_module(tmp_path, comparator):
    from torchrl.envs import Compose, InitTracker, TransformedEnv

    from torchrl_multicalf import GeometricRelax
    from torchrl_multicalf.keys import state_shape
    from torchrl_multicalf.testing import MockEnv

    def q(w, b):
        return LinearValue(w, bias=b, in_keys=["observation", "action"], out_key="state_action_value")

    bases = [(ConstantActor([1.0]), q([0.5, 0.3, 0.1], 0.2)), (ConstantActor([2.0]), q([1.0, -0.2, 0.3], 1.0))]
    alt = (ConstantActor([-1.0]), LinearValue([0.2, -0.1], bias=1.0))
    policy = MultiCALFModule.from_policies(bases, alt, relax=GeometricRelax(0.9, 0.8), comparator=comparator, seed=2)
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    ro = env.rollout(12, policy, break_when_any_done=False)
    assert ro["multicalf", "use_base"].any() and not ro["multicalf", "use_base"].all()
    step = torch.export.load(export_policy(policy, ro["observation"][:, 0], tmp_path / "k.pt2")).module()
    state = [
        torch.zeros(2, *state_shape(n, 2), dtype=torch.int64 if n in ("step", "base_count") else torch.float32)
        for n in STATE_KEYS
    ]
    for t in range(12):
        action, use_base, *state = step(
            ro["observation"][:, t], ro["is_init"][:, t], ro["multicalf", "uniform"][:, t], *state
        )
        assert action.tolist() == ro["action"][:, t].tolist(), t
        assert use_base.tolist() == ro["multicalf", "use_base"][:, t].tolist()
        assert state[0].tolist() == ro["next", "multicalf", "v_dagger_base"][:, t].tolist()


def test_every_option_reaches_the_exported_program(tmp_path):
    # export holds the policy's options object: a change of any option (here all of them away from their
    # defaults) shows in the deployed program's decisions, not only the six that export once copied by hand
    import dataclasses

    from torchrl.envs import Compose, InitTracker, TransformedEnv

    from torchrl_multicalf import PolynomialRelax
    from torchrl_multicalf.modules.options import MultiCALFOptions
    from torchrl_multicalf.testing import MockEnv

    options = MultiCALFOptions(
        relax=PolynomialRelax(p_relax=0.9, power=1.5),
        nu=0.3,
        improvement="paper",
        monotone_guard=True,
        seed=4,
        coin_key="observation_and_index",
    )
    defaults = MultiCALFOptions()
    changed = [f.name for f in dataclasses.fields(options) if getattr(options, f.name) != getattr(defaults, f.name)]
    assert set(changed) >= {"relax", "nu", "improvement", "monotone_guard", "comparator", "seed", "coin_key"}
    policy = MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.5], bias=2.0),
        ConstantActor([-1.0]),
        LinearValue([0.1, 0.0], bias=1.0),
        options=options,
    )
    step_function = torch.export.load(export_policy(policy, torch.zeros(3, 2), tmp_path / "options.pt2")).module()
    assert policy.rule.options is options
    env = TransformedEnv(MockEnv([3, 5, 4]), Compose(InitTracker(), policy.make_tensordict_primer()))
    ro = env.rollout(12, policy, break_when_any_done=False)
    use = ro["multicalf", "use_base"]
    assert use.any() and not use.all()
    ints = ("step", "base_count", "episode_key")
    state = [torch.zeros(3, 1, dtype=torch.int64 if n in ints else torch.float32) for n in STATE_KEYS]
    for t in range(12):
        action, use_base, *state = step_function(
            ro["observation"][:, t], ro["is_init"][:, t], ro["multicalf", "uniform"][:, t], *state
        )
        assert use_base.tolist() == use[:, t].tolist(), t
        assert action.tolist() == ro["action"][:, t].tolist(), t
        for name, value in zip(STATE_KEYS, state, strict=True):
            assert value.tolist() == ro["next", "multicalf", name][:, t].tolist(), (t, name)
    # and the same program with one option changed decides otherwise: the options are not ignored
    other = MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.5], bias=2.0),
        ConstantActor([-1.0]),
        LinearValue([0.1, 0.0], bias=1.0),
        options=options.replace(relax=PolynomialRelax(p_relax=0.0, power=1.5)),
    )
    other_step = torch.export.load(export_policy(other, torch.zeros(3, 2), tmp_path / "other.pt2")).module()
    state = [torch.zeros(3, 1, dtype=torch.int64 if n in ("step", "base_count") else torch.float32) for n in STATE_KEYS]
    decisions = []
    for t in range(12):
        _, use_base, *state = other_step(
            ro["observation"][:, t], ro["is_init"][:, t], ro["multicalf", "uniform"][:, t], *state
        )
        decisions.append(use_base)
    assert not torch.equal(torch.stack(decisions, 1), use)
