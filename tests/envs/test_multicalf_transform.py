"""MultiCALFTransform through TorchRL's transform checklist, and against MultiCALFModule."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import (
    Compose,
    InitTracker,
    ParallelEnv,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    check_env_specs,
)

from torchrl_multicalf import GeometricRelax, MultiCALFModule, MultiCALFTransform
from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

LENGTHS = [3, 5, 4]
Q_BASE = dict(weight=[0.5, 0.3, 0.0], bias=0.2, in_keys=["observation", "action"])
V_ALT = dict(weight=[0.2, -0.1], bias=1.0)


def make_transform(seed=0, **kw):
    kw.setdefault("relax", GeometricRelax(0.9, 0.8))
    return MultiCALFTransform(
        ConstantActor([-1.0]),
        LinearValue(**Q_BASE),
        LinearValue(**V_ALT),
        generator=torch.Generator().manual_seed(seed),
        nu=0.05,
        **kw,
    )


def wrap(env, transform):
    return TransformedEnv(env, Compose(InitTracker(), transform))


class TestMultiCALFTransform:
    def test_single_env_specs(self):
        check_env_specs(wrap(MockEnv(4), make_transform()))

    def test_batched_env_specs(self):
        check_env_specs(wrap(MockEnv(LENGTHS), make_transform()))

    @pytest.mark.parametrize("cls", [SerialEnv, ParallelEnv])
    def test_serial_and_parallel(self, cls):
        transform = make_transform()
        env = wrap(cls(3, [functools.partial(MockEnv, n) for n in LENGTHS]), transform)
        try:
            check_env_specs(env)
            transform.rule.generator.manual_seed(4)  # check_env_specs drew coins
            ro = env.rollout(12, ConstantActor([1.0]), break_when_any_done=False)
        finally:
            env.close()
        self._check_same_as_module(ro, seed=4, steps=12)

    def test_in_compose_with_other_transforms(self):
        env = TransformedEnv(MockEnv(LENGTHS), Compose(StepCounter(), InitTracker(), make_transform()))
        check_env_specs(env)
        ro = env.rollout(7, ConstantActor([1.0]), break_when_any_done=False)
        assert torch.equal(ro["multicalf", "step"], ro["step_count"])

    def test_same_decisions_as_module(self):
        ro = wrap(MockEnv(LENGTHS), make_transform(seed=9)).rollout(15, ConstantActor([1.0]), break_when_any_done=False)
        self._check_same_as_module(ro, seed=9, steps=15)

    def _check_same_as_module(self, ro, seed, steps):
        module = MultiCALFModule(
            ConstantActor([1.0]),
            LinearValue(**Q_BASE),
            ConstantActor([-1.0]),
            LinearValue(**V_ALT),
            relax=GeometricRelax(0.9, 0.8),
            nu=0.05,
            generator=torch.Generator().manual_seed(seed),
        )
        env = TransformedEnv(MockEnv(LENGTHS), Compose(InitTracker(), module.make_tensordict_primer()))
        ref = env.rollout(steps, module, break_when_any_done=False)
        assert torch.equal(ro["action"], ref["action"])
        for key in (
            "use_base",
            "rho",
            "value_base",
            "value_alt",
            "uniform",
            "action_base",
            "action_alt",
        ):
            assert torch.equal(ro["next", "multicalf", key], ref["multicalf", key]), key
        for key in ("step", "base_count", "v_dagger_base", "v_dagger_alt"):
            assert torch.equal(ro["next", "multicalf", key], ref["next", "multicalf", key]), key

    def test_executed_action_is_recorded(self):
        ro = wrap(MockEnv(LENGTHS), make_transform(seed=2)).rollout(10, ConstantActor([1.0]), break_when_any_done=False)
        use = ro["next", "multicalf", "use_base"]
        assert use.any() and not use.all()
        assert torch.equal(ro["action"], torch.where(use, 1.0, -1.0))
        assert bool((ro["next", "multicalf", "action_base"] == 1.0).all())
        # the env really executed the recorded action: x' - x == action
        dx = ro["next", "observation"][..., 1:] - ro["observation"][..., 1:]
        assert torch.equal(dx, ro["action"])

    def test_collector_and_td3_loss_train_on_executed(self):
        env = wrap(MockEnv(LENGTHS), make_transform(seed=1))
        actor = make_td3_actor(2, env.action_spec_unbatched, hidden_sizes=(8,))
        collector = Collector(env, actor, frames_per_batch=30, total_frames=30, auto_register_policy_transforms=False)
        batch = next(iter(collector))
        collector.shutdown()
        diag = batch["next", "multicalf"]
        expected = torch.where(diag["use_base"], diag["action_base"], diag["action_alt"])
        assert torch.equal(batch["action"], expected)
        assert not torch.equal(batch["action"], diag["action_base"])
        buffer = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=8)
        buffer.extend(batch.reshape(-1))
        loss, _ = make_td3_loss(actor, make_td3_qvalue(2, 1, hidden_sizes=(8,)), env.action_spec_unbatched)
        stored = buffer.storage[:30]
        assert torch.equal(stored["action"], expected.reshape(-1, 1))
        q_loss, _ = loss.value_loss(stored)
        assert torch.isfinite(q_loss)

    def test_reset_per_env(self):
        ro = wrap(MockEnv(LENGTHS), make_transform()).rollout(9, ConstantActor([1.0]), break_when_any_done=False)
        assert ro["multicalf", "step"].squeeze(-1).tolist() == [
            [0, 1, 2, 0, 1, 2, 0, 1, 2],
            [0, 1, 2, 3, 4, 0, 1, 2, 3],
            [0, 1, 2, 3, 0, 1, 2, 3, 0],
        ]

    def test_no_parent(self):
        t = make_transform()
        with pytest.raises(RuntimeError, match="MultiCALFTransform needs a parent env"):
            t.inv(MockEnv(LENGTHS).rand_step(MockEnv(LENGTHS).reset()))

    def test_in_replay_buffer(self):
        buffer = ReplayBuffer(storage=LazyTensorStorage(10), transform=make_transform())
        data = MockEnv(LENGTHS).rollout(2)
        with pytest.raises(RuntimeError, match="needs a parent env"):
            buffer.extend(data.reshape(-1))

    def test_missing_init_tracker(self):
        env = TransformedEnv(MockEnv(LENGTHS), make_transform())
        with pytest.raises(KeyError, match="needs an InitTracker"):
            env.rollout(2, ConstantActor([1.0]))

    def test_unwritable_action(self):
        class Expanded(torch.nn.Module):
            def forward(self, obs):
                return torch.ones(1).expand(*obs.shape[:-1], 1)

        from tensordict.nn import TensorDictModule

        policy = TensorDictModule(Expanded(), in_keys=["observation"], out_keys=["action"])
        env = wrap(MockEnv(LENGTHS), make_transform())
        with pytest.raises(RuntimeError, match="overwriting the policy's 'action' tensor in place"):
            env.rollout(2, policy)

    def test_invalid_hyperparameters(self):
        with pytest.raises(ValueError, match="nu must be a finite float > 0"):
            MultiCALFTransform(ConstantActor([1.0]), LinearValue(**Q_BASE), LinearValue(**V_ALT), nu=-1.0)

    def test_invalid_generator(self):
        with pytest.raises(TypeError, match="generator must be a torch.Generator"):
            MultiCALFTransform(ConstantActor([1.0]), LinearValue(**Q_BASE), LinearValue(**V_ALT), generator=3)


def reference_decisions(observation, is_init, uniform, *, p_relax=0.9, decay=0.8, nu=0.05):
    """Algorithm 1 for one env in Python floats, from the recorded observations and coins.

    Uses the critics' closed forms (``Q_BASE`` on the proposal 1.0, ``V_ALT``), not the rule's code.
    """
    out = []
    vdb = vda = 0.0
    step = 0
    rows = zip(observation.tolist(), is_init.flatten().tolist(), uniform.flatten().tolist(), strict=True)
    for (t_obs, x), init, u in rows:
        vb = 0.5 * t_obs + 0.3 * x + 0.0 * 1.0 + 0.2
        va = 0.2 * t_obs - 0.1 * x + 1.0
        if init:
            vdb, vda, step = vb, va, 0
        rho = p_relax * decay**step
        rb = (vb - vdb) / (abs(vdb) + 1e-8)
        ra = (va - vda) / (abs(vda) + 1e-8)
        use = u < rho and rb > ra
        out.append({"use_base": use, "rho": rho, "value_base": vb, "value_alt": va, "uniform": u})
        if vb - vdb >= nu:
            vdb = vb
        if va - vda >= nu:
            vda = va
        step += 1
    return out


def check_diagnostics(data):
    """``("next", "multicalf", ...)`` matches the reference loop; the root holds the previous step's."""
    diag_next = data["next", "multicalf"]
    for i in range(data.shape[0]):
        ref = reference_decisions(data["observation"][i], data["is_init"][i], diag_next["uniform"][i])
        for t, r in enumerate(ref):
            assert bool(diag_next["use_base"][i, t]) == r["use_base"], (i, t)
            for name in ("rho", "value_base", "value_alt", "uniform"):
                assert diag_next[name][i, t].item() == pytest.approx(r[name], rel=1e-5, abs=1e-5), (i, t, name)
            assert torch.equal(diag_next["action_base"][i, t], torch.ones(1))
            assert torch.equal(diag_next["action_alt"][i, t], -torch.ones(1))
            expected_action = 1.0 if r["use_base"] else -1.0
            assert data["action"][i, t].item() == expected_action
            root = data["multicalf"][i, t]
            if data["is_init"][i, t]:
                assert not root["use_base"].any() and root["uniform"].eq(0).all()
            else:
                for name in ("use_base", "uniform", "rho", "value_base"):
                    assert torch.equal(root[name], diag_next[name][i, t - 1]), (i, t, name)
    uses = diag_next["use_base"]
    assert uses.any() and not uses.all()


class TestDiagnosticsAgainstReference:
    def test_along_a_rollout(self):
        env = wrap(MockEnv(LENGTHS), make_transform(seed=3))
        ro = env.rollout(14, ConstantActor([1.0]), break_when_any_done=False)
        check_diagnostics(ro)

    def test_across_collector_batches(self):
        env = wrap(MockEnv(LENGTHS), make_transform(seed=5))
        collector = Collector(
            env, ConstantActor([1.0]), frames_per_batch=12, total_frames=48, auto_register_policy_transforms=False
        )
        batches = list(collector)
        collector.shutdown()
        data = torch.cat(batches, dim=-1)  # [3 envs, 16 steps]: batch boundaries fall inside episodes
        assert data.shape == torch.Size([3, 16])
        check_diagnostics(data)


class TestNestedGuards:
    """Two transforms in one env, each with its own state_key (a learned guard guarded again)."""

    @staticmethod
    def guard(state_key, alternative, seed):
        # critics of the step index t only (not of x, the running sum of executed actions): the inner guard then
        # sees the same values nested or alone
        return MultiCALFTransform(
            ConstantActor([alternative]),
            LinearValue(weight=[0.5, 0.0, 0.1], bias=0.2, in_keys=["observation", "action"]),
            LinearValue(weight=[0.3, 0.0], bias=1.0),
            relax=GeometricRelax(1.0, 0.9),
            nu=0.05,
            seed=seed,
            state_key=state_key,
        )

    def test_each_guard_records_its_own_decision(self):
        env = TransformedEnv(
            MockEnv(LENGTHS), Compose(InitTracker(), self.guard("a", -1.0, 0), self.guard("b", -2.0, 1))
        )
        check_env_specs(env)
        ro = env.rollout(12, ConstantActor([1.0]), break_when_any_done=False)
        a, b = ro["next", "a"], ro["next", "b"]
        # inverse transforms run last to first: "b" guards the policy's proposal, "a" guards b's executed action
        assert bool((b["action_alt"] == -2.0).all()) and bool((a["action_alt"] == -1.0).all())
        assert bool((b["action_base"] == 1.0).all())
        b_executed = torch.where(b["use_base"], 1.0, -2.0)
        assert torch.equal(a["action_base"], b_executed)
        assert torch.equal(ro["action"], torch.where(a["use_base"], b_executed, -1.0))
        # both decided both ways, and each counts its own steps and base actions
        for guard in (a, b):
            assert 0 < int(guard["use_base"].sum()) < guard["use_base"].numel()
        assert torch.equal(a["step"], b["step"])

    def test_each_guard_matches_it_alone(self):
        # the inner guard "b" decides as it does alone in the env (its proposal is the policy's either way)
        def rollout(*guards):
            env = TransformedEnv(MockEnv(LENGTHS), Compose(InitTracker(), *guards))
            return env.rollout(12, ConstantActor([1.0]), break_when_any_done=False)

        nested = rollout(self.guard("a", -1.0, 0), self.guard("b", -2.0, 1))
        alone = rollout(self.guard("b", -2.0, 1))
        for name in ("use_base", "action_base", "action_alt", "step", "base_count", "v_dagger_base", "uniform"):
            assert torch.equal(nested["next", "b", name], alone["next", "b", name]), name

    def test_one_state_key_twice_is_refused(self):
        env = TransformedEnv(
            MockEnv(LENGTHS), Compose(InitTracker(), self.guard("a", -1.0, 0), self.guard("a", -2.0, 1))
        )
        with pytest.raises(ValueError, match="already has an entry 'a'.*its own state_key"):
            env.reset()


class TestStaleKeys:
    """A ProbabilisticActor's log-probability is not left on an action it did not execute."""

    def test_log_prob_is_nan_where_the_alternative_acted(self):
        from tensordict.nn import NormalParamExtractor, TensorDictModule
        from torchrl.modules import ProbabilisticActor, TanhNormal

        torch.manual_seed(0)
        net = torch.nn.Sequential(torch.nn.Linear(2, 2), NormalParamExtractor())
        actor = ProbabilisticActor(
            TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            distribution_class=TanhNormal,
            return_log_prob=True,
        )
        guard = MultiCALFTransform(
            ConstantActor([-1.0]),
            LinearValue(**Q_BASE),
            LinearValue(**V_ALT),
            relax=GeometricRelax(1.0, 0.9),
            nu=0.05,
            seed=3,
        )
        env = TransformedEnv(MockEnv([6, 6]), Compose(InitTracker(), guard))
        with pytest.raises(RuntimeError, match=r"wrote 'action_log_prob'.*torch.no_grad\(\)"):
            env.rollout(6, actor, break_when_any_done=False)  # with gradients: refused, naming the options
        with torch.no_grad():  # as a collector runs
            ro = env.rollout(6, actor, break_when_any_done=False)
        executed = ro["next", "multicalf", "use_base"]
        assert 0 < int(executed.sum()) < executed.numel()
        log_prob = ro["action_log_prob"].unsqueeze(-1)
        assert bool(log_prob[~executed].isnan().all()) and bool(log_prob[executed].isfinite().all())
        assert bool(ro["loc"][~executed.squeeze(-1)].isnan().all())
        # where the proposal was executed the entries are the policy's own: its log-prob of the executed action
        with torch.no_grad():
            dist = actor.get_dist(ro.select("observation"))
        recomputed = dist.log_prob(ro["action"]).unsqueeze(-1)
        torch.testing.assert_close(log_prob[executed], recomputed[executed])

    def test_stale_keys_can_be_turned_off(self):
        guard = MultiCALFTransform(
            ConstantActor([-1.0]), LinearValue(**Q_BASE), LinearValue(**V_ALT), seed=3, stale_keys=()
        )
        assert guard.stale_keys == [] and "choice" in guard.diagnostics


class TestSeededCoins:
    """The transform and the module draw one coin sequence for one seed, keyed by each episode's first observation."""

    @staticmethod
    def pendulum():
        from torchrl_multicalf.envs import make_gym_env

        return make_gym_env("Pendulum-v1", num_envs=3, seed=11)

    def test_transform_draws_the_modules_coins(self):
        q_base = LinearValue([0.5, -0.3, 0.1, 0.2], bias=-1.0, in_keys=["observation", "action"])
        v_alt = LinearValue([0.2, 0.1, -0.1], bias=-2.0)
        options = dict(relax=GeometricRelax(0.9, 0.95), nu=0.05, seed=3)
        module = MultiCALFModule(ConstantActor([1.0]), q_base, ConstantActor([-1.0]), v_alt, **options)
        env = self.pendulum()
        env.append_transform(module.make_tensordict_primer())
        ref = env.rollout(30, module, break_when_any_done=False)
        guarded = self.pendulum()
        guarded.append_transform(MultiCALFTransform(ConstantActor([-1.0]), q_base, v_alt, **options))
        ro = guarded.rollout(30, ConstantActor([1.0]), break_when_any_done=False)
        assert torch.equal(ro["next", "multicalf", "uniform"], ref["multicalf", "uniform"])
        assert torch.equal(ro["action"], ref["action"]) and ref["multicalf", "use_base"].any()
        assert torch.equal(ro["next", "multicalf", "episode_key"], ref["next", "multicalf", "episode_key"])
        # three start states, three coin sequences
        assert len(set(ref["next", "multicalf", "episode_key"][:, 0].flatten().tolist())) == 3

    def test_float64_critics(self):
        q_base = LinearValue([0.5, -0.3, 0.1], bias=-1.0, in_keys=["observation", "action"]).double()
        v_alt = LinearValue([0.2, 0.1], bias=-2.0).double()
        env = MockEnv(LENGTHS)
        cast = TensorDictModule(lambda x: x.double(), in_keys=["observation"], out_keys=["observation"])
        actor = TensorDictSequential(cast, ConstantActor([-1.0]))
        transform = MultiCALFTransform(actor, q_base, v_alt, seed=0, dtype=torch.float64)
        ro = wrap(env, transform).rollout(
            6, TensorDictSequential(cast, ConstantActor([1.0])), break_when_any_done=False
        )
        assert ro["next", "multicalf", "v_dagger_base"].dtype == torch.float64
        with pytest.raises(TypeError, match=r"MultiCALFTransform\(\.\.\., dtype=torch.float64\)"):
            wrap(MockEnv(LENGTHS), MultiCALFTransform(actor, q_base, v_alt, seed=0)).rollout(
                2, TensorDictSequential(cast, ConstantActor([1.0]))
            )
        with pytest.raises(TypeError, match="dtype must be a floating torch.dtype"):
            MultiCALFTransform(actor, q_base, v_alt, dtype=torch.int64)
