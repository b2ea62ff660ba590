"""MultiCALFModule against a plain per-env loop of Algorithm 1, in envs and collectors."""

from __future__ import annotations

import functools
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import Compose, InitTracker, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.modules.utils import get_primers_from_module

from torchrl_multicalf import GeometricRelax, MultiCALFModule, PolynomialRelax
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

LENGTHS = [3, 5, 4]
W_BASE, B_BASE = [0.5, 0.3], 0.2
W_ALT, B_ALT = [0.2, -0.1], 1.0


def make_policy(seed=0, **kw):
    kw.setdefault("relax", GeometricRelax(p_relax=0.9, decay=0.8))
    kw.setdefault("nu", 0.05)
    kw.setdefault("generator", torch.Generator().manual_seed(seed))
    return MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue(W_BASE, bias=B_BASE),
        ConstantActor([-1.0]),
        LinearValue(W_ALT, bias=B_ALT),
        **kw,
    )


def always_better_base(relax, seed):
    """The base always shows the larger relative improvement (V_b = 10 t + 1, V_a = 1)."""
    return MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([10.0, 0.0], bias=1.0),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0], bias=1.0),
        relax=relax,
        nu=1e-6,
        generator=torch.Generator().manual_seed(seed),
    )


def wrap(env, policy):
    return TransformedEnv(env, Compose(InitTracker(), policy.make_tensordict_primer()))


def reference_rollout(lengths, steps, seed=None, coins=None, p_relax=0.9, decay=0.8, nu=0.05):
    """Algorithm 1, one env at a time in plain Python floats.

    The coins come from the same generator stream as the module's (``seed``), or are given as a
    ``[B, T]`` tensor (a collector may call its policy once while it sets up, shifting the stream).
    """
    if coins is None:
        gen = torch.Generator().manual_seed(seed)
        coins = [torch.rand((len(lengths), 1), generator=gen).flatten().tolist() for _ in range(steps)]
    else:
        coins = coins.T.tolist()
    f32 = lambda x: float(torch.tensor(x, dtype=torch.float32))  # noqa: E731
    out = []
    for i, length in enumerate(lengths):
        t = x = 0.0
        k, vdb, vda, actions, steps_seen, counts = 0, None, None, [], [], []
        count = 0
        for n in range(steps):
            vb = f32(W_BASE[0] * t + W_BASE[1] * x + B_BASE)
            va = f32(W_ALT[0] * t + W_ALT[1] * x + B_ALT)
            if t == 0.0:  # episode start: v† := V(S0), t := 0
                vdb, vda, k, count = vb, va, 0, 0
            rb = (vb - vdb) / (abs(vdb) + 1e-8)
            ra = (va - vda) / (abs(vda) + 1e-8)
            use_base = coins[n][i] < f32(p_relax * decay**k) and rb > ra
            a = 1.0 if use_base else -1.0
            count += use_base
            if vb - vdb >= nu:
                vdb = vb
            if va - vda >= nu:
                vda = va
            actions.append(a)
            steps_seen.append(k)
            counts.append(count)
            k += 1
            t, x = t + 1, x + a
            if t >= length:
                t = x = 0.0
        out.append((actions, steps_seen, counts))
    return out


def check_against_reference(ro, lengths, seed=None, recorded_coins=False):
    coins = ro["multicalf", "uniform"].squeeze(-1) if recorded_coins else None
    ref = reference_rollout(lengths, ro.shape[-1], seed, coins=coins)
    for i, (actions, steps, counts) in enumerate(ref):
        assert ro["action"][i].flatten().tolist() == actions
        assert ro["multicalf", "step"][i].flatten().tolist() == steps
        assert ro["next", "multicalf", "base_count"][i].flatten().tolist() == counts


class TestMultiCALFModule:
    def test_matches_reference_loop(self):
        policy = make_policy(seed=3)
        ro = wrap(MockEnv(LENGTHS), policy).rollout(23, policy, break_when_any_done=False)
        check_against_reference(ro, LENGTHS, seed=3)
        assert ro["multicalf", "use_base"].any() and not ro["multicalf", "use_base"].all()

    @pytest.mark.parametrize("cls", [SerialEnv, ParallelEnv])
    def test_batched_envs(self, cls):
        policy = make_policy(seed=5)
        fns = [functools.partial(MockEnv, n) for n in LENGTHS]
        env = wrap(cls(len(LENGTHS), fns), policy)
        try:
            ro = env.rollout(17, policy, break_when_any_done=False)
        finally:
            env.close()
        check_against_reference(ro, LENGTHS, seed=5)

    def test_reset_mid_batch(self):
        policy = make_policy(seed=1)
        ro = wrap(MockEnv(LENGTHS), policy).rollout(12, policy, break_when_any_done=False)
        steps = ro["multicalf", "step"].squeeze(-1)
        assert steps.tolist() == [
            [0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2],
            [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1],
            [0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3],
        ]
        # v† restarts at V(S0) of each env's own episode, never its neighbours'
        v0 = torch.tensor(B_BASE)
        starts = ro["is_init"].squeeze(-1)
        assert torch.equal(
            ro["next", "multicalf", "value_base_init"].squeeze(-1)[starts],
            v0.expand(int(starts.sum())),
        )

    def test_collector_across_batches(self):
        policy = make_policy(seed=7)
        env = wrap(MockEnv(LENGTHS), policy)
        collector = Collector(env, policy, frames_per_batch=15, total_frames=45, auto_register_policy_transforms=False)
        batches = [b.clone() for b in collector]
        collector.shutdown()
        ro = torch.cat(batches, dim=-1)
        check_against_reference(ro, LENGTHS, recorded_coins=True)

    def test_multisync_collector(self):
        policy = make_policy(generator=None)  # each worker draws from its own (seeded) global RNG
        make_env = functools.partial(_env_for_workers, LENGTHS)
        collector = MultiSyncCollector(
            [make_env, make_env], policy, frames_per_batch=30, total_frames=60, cat_results="stack"
        )
        batches = list(collector)
        collector.shutdown()
        steps = torch.cat([b["multicalf", "step"] for b in batches], -2)
        stepc = torch.cat([b["observation"][..., :1].long() for b in batches], -2)
        assert torch.equal(steps, stepc)  # the counter follows each worker's own episodes

    def test_base_frequency_matches_rho(self):
        # The base always shows the larger improvement (V_b = 10 t, V_a flat), so P(base at t) = rho_t.
        relax = GeometricRelax(p_relax=0.8, decay=0.7)
        policy = always_better_base(relax, seed=11)
        n_envs, horizon = 4000, 6
        env = wrap(MockEnv([100] * n_envs), policy)
        ro = env.rollout(horizon, policy)
        freq = ro["multicalf", "use_base"].float().mean(0).flatten()
        rho = relax(torch.arange(horizon)).flatten()
        rho[0] = 0.0  # at t = 0 both improvements are 0: the alternative acts
        # 5-sigma binomial tolerance per step: false-failure rate < 1e-5 over the 6 steps
        tol = 5 * torch.sqrt(rho * (1 - rho) / n_envs) + 1e-6
        assert bool(((freq - rho).abs() <= tol).all()), (freq, rho)

    @pytest.mark.parametrize("relax", [GeometricRelax(0.8, 0.9), PolynomialRelax(1.0, 1.5)])
    def test_base_count_below_total(self, relax):
        # Theorem 1's mechanism: E[base_count] <= sum_t rho_t, even when the base always looks better.
        policy = always_better_base(relax, seed=2)
        n_envs = 2000
        ro = wrap(MockEnv([60] * n_envs), policy).rollout(60, policy)
        counts = ro["next", "multicalf", "base_count"][:, -1].double()
        # one-sided 5-sigma bound on the sample mean (false-failure rate < 3e-7)
        assert counts.mean() <= relax.total() + 5 * counts.std() / math.sqrt(n_envs)

    @pytest.mark.parametrize("batch_size", [(), (3,), (2, 3)])
    def test_batch_shapes(self, batch_size):
        policy = make_policy()
        shape = (*batch_size, 1)
        td = TensorDict(
            observation=torch.zeros(*batch_size, 2),
            is_init=torch.ones(shape, dtype=torch.bool),
            multicalf=TensorDict(
                v_dagger_base=torch.zeros(shape),
                v_dagger_alt=torch.zeros(shape),
                step=torch.zeros(shape, dtype=torch.int64),
                base_count=torch.zeros(shape, dtype=torch.int64),
                value_base_init=torch.zeros(shape),
                episode_key=torch.zeros(shape, dtype=torch.int64),
                batch_size=batch_size,
            ),
            batch_size=batch_size,
        )
        out = policy(td)
        assert out["action"].shape == (*batch_size, 1)
        assert out["next", "multicalf", "step"].shape == shape
        assert bool((out["next", "multicalf", "step"] == 1).all())
        assert bool((out["next", "multicalf", "v_dagger_base"] == B_BASE).all())

    def test_missing_primer(self):
        policy = make_policy()
        env = TransformedEnv(MockEnv(LENGTHS), InitTracker())
        with pytest.raises(KeyError, match=r"Add InitTracker\(\) and policy.make_tensordict_primer\(\)"):
            env.rollout(2, policy)

    def test_primer_found_by_torchrl(self):
        policy = make_policy()
        primers = get_primers_from_module(policy)
        assert sorted(primers.primers["multicalf"].keys()) == [
            "base_count",
            "episode_key",
            "step",
            "v_dagger_alt",
            "v_dagger_base",
            "value_base_init",
        ]

    def test_value_with_several_out_keys(self):
        two = TensorDictModule(lambda x: (x, x), in_keys=["observation"], out_keys=["a", "b"])
        with pytest.raises(ValueError, match=r"base_value must write exactly one out_key .*\['a', 'b'\]"):
            MultiCALFModule(ConstantActor([1.0]), two, ConstantActor([1.0]), LinearValue([1.0, 1.0]))

    def test_action_shapes_differ(self):
        policy = MultiCALFModule(
            ConstantActor([1.0]),
            LinearValue([1.0, 0.0]),
            ConstantActor([1.0, 2.0]),
            LinearValue([1.0, 0.0]),
        )
        env = wrap(MockEnv(LENGTHS), policy)
        with pytest.raises(
            ValueError,
            match=r"base_actor \(ConstantActor\) gave \[3, 1\] and alt_actor \(ConstantActor\) gave \[3, 2\]",
        ):
            env.rollout(2, policy)

    @pytest.mark.parametrize(
        "kwargs, err, match",
        [
            ({"nu": -1.0}, ValueError, "nu must be a finite float > 0"),
            ({"improvement": "abs"}, ValueError, "improvement must be one of"),
            (
                {"relax": 0.9},
                TypeError,
                "relax must be a torchrl_multicalf.schedules.RelaxSchedule",
            ),
            ({"generator": 3}, TypeError, "generator must be a torch.Generator"),
        ],
    )
    def test_invalid_hyperparameters(self, kwargs, err, match):
        with pytest.raises(err, match=match):
            make_policy(**kwargs)

    def test_non_module_actor(self):
        with pytest.raises(TypeError, match="base_actor must be a tensordict.nn.TensorDictModuleBase"):
            MultiCALFModule(lambda td: td, LinearValue([1.0]), ConstantActor([1.0]), LinearValue([1.0]))

    def test_nan_critic_falls_back(self):
        nan_value = LinearValue([float("nan"), 0.0])
        policy = MultiCALFModule(
            ConstantActor([1.0]),
            nan_value,
            ConstantActor([-1.0]),
            LinearValue([1.0, 0.0]),
            relax=GeometricRelax(1.0, 0.9),
        )
        ro = wrap(MockEnv(LENGTHS), policy).rollout(6, policy, break_when_any_done=False)
        assert bool((ro["action"] == -1.0).all())
        assert bool(ro["multicalf", "nonfinite"].all())
        assert int(ro["multicalf", "nonfinite"].sum()) == 18  # counted, every step of every env

    def test_q_critic_sees_its_branch_action(self):
        q = LinearValue([0.0, 0.0, 1.0], in_keys=["observation", "action"])  # Q(s, a) = a
        policy = MultiCALFModule(ConstantActor([0.7]), q, ConstantActor([-0.4]), q)
        ro = wrap(MockEnv(LENGTHS), policy).rollout(2, policy)
        assert ro["multicalf", "value_base"].flatten().tolist() == pytest.approx([0.7] * 6)
        assert ro["multicalf", "value_alt"].flatten().tolist() == pytest.approx([-0.4] * 6)

    def test_diagnostics_written(self):
        policy = make_policy()
        ro = wrap(MockEnv(LENGTHS), policy).rollout(3, policy)
        for key in (
            "use_base",
            "rho",
            "value_base",
            "value_alt",
            "uniform",
            "action_base",
            "action_alt",
            "nonfinite",
        ):
            assert ("multicalf", key) in ro.keys(True)
        assert ro["multicalf", "rho"][:, 0].flatten().tolist() == pytest.approx([0.9] * 3)
        use = ro["multicalf", "use_base"]
        assert torch.equal(
            ro["action"],
            torch.where(use, ro["multicalf", "action_base"], ro["multicalf", "action_alt"]),
        )

    def test_state_dict_round_trip(self):
        from torchrl.data import Bounded

        from torchrl_multicalf.agents import (
            make_ppo_actor,
            make_ppo_value,
            make_td3_actor,
            make_td3_qvalue,
        )
        from torchrl_multicalf.modules import TwinQValue

        spec = Bounded(-1.0, 1.0, shape=(1,))

        def build():
            pv = make_ppo_value(2, hidden_sizes=(8,))
            return MultiCALFModule(
                make_td3_actor(2, spec, hidden_sizes=(8,)),
                TwinQValue([make_td3_qvalue(2, 1, hidden_sizes=(8,)) for _ in range(2)]),
                make_ppo_actor(2, spec, hidden_sizes=(8,)),
                pv,
            )

        torch.manual_seed(0)
        a = build()
        torch.manual_seed(1)
        b = build()
        b.load_state_dict(a.state_dict())
        obs = torch.randn(4, 2)
        from torchrl.envs import ExplorationType, set_exploration_type

        def run(m):
            td = TensorDict(
                observation=obs,
                is_init=torch.ones(4, 1, dtype=torch.bool),
                multicalf=make_policy().make_tensordict_primer().primers["multicalf"].expand(4).zero(),
                batch_size=[4],
            )
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                return m(td)

        ta, tb = run(a), run(b)
        assert torch.equal(ta["multicalf", "action_base"], tb["multicalf", "action_base"])
        assert torch.equal(ta["multicalf", "action_alt"], tb["multicalf", "action_alt"])
        assert torch.equal(ta["multicalf", "value_base"], tb["multicalf", "value_base"])

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
    def test_cuda(self):
        policy = make_policy().to("cuda")
        policy.rule.generator = torch.Generator(device="cuda").manual_seed(0)
        env = wrap(MockEnv(LENGTHS, device="cuda"), policy)
        ro = env.rollout(8, policy, break_when_any_done=False)
        assert ro["action"].device.type == "cuda"
        assert ro["multicalf", "step"].device.type == "cuda"

    def test_composes_in_sequential(self):
        policy = make_policy()
        seq = TensorDictSequential(policy)
        ro = wrap(MockEnv(LENGTHS), policy).rollout(3, seq)
        assert ro["multicalf", "step"][:, -1].flatten().tolist() == [2, 2, 2]


def _env_for_workers(lengths):
    policy = make_policy(generator=None)
    return wrap(MockEnv(lengths), policy)


class TestStateDtype:
    """The state follows the critics' dtype, or the mismatch is refused (never written silently against the specs)."""

    @staticmethod
    def policy():
        from tensordict.nn import TensorDictModule

        def critic(weight):
            return TensorDictModule(
                lambda obs: (obs.double() * weight).sum(-1, keepdim=True), in_keys=["observation"], out_keys=["v"]
            )

        return MultiCALFModule(ConstantActor([1.0]), critic(1.0), ConstantActor([-1.0]), critic(0.5), seed=0)

    def test_float64_critics_with_float32_state_are_refused(self):
        policy = self.policy()
        env = TransformedEnv(MockEnv([3, 4]), Compose(InitTracker(), policy.make_tensordict_primer()))
        with pytest.raises(TypeError, match=r"torch.float64 \(base\).*state is torch.float32.*dtype=torch.float64"):
            env.rollout(3, policy)

    def test_float64_primer_gives_a_float64_state_that_matches_its_specs(self):
        from torchrl.envs import check_env_specs

        policy = self.policy()
        primer = policy.make_tensordict_primer(dtype=torch.float64)
        env = TransformedEnv(MockEnv([3, 4]), Compose(InitTracker(), primer))
        check_env_specs(env)
        ro = env.rollout(5, policy, break_when_any_done=False)
        for name in ("v_dagger_base", "v_dagger_alt", "value_base_init"):
            assert ro["next", "multicalf", name].dtype == torch.float64
            assert env.full_observation_spec["multicalf", name].dtype == torch.float64
        assert ro["next", "multicalf", "step"].dtype == torch.int64


class TestPlainLoop:
    """initial_state / next_state carry the rule's state outside a TorchRL env: the same decisions as a rollout."""

    def test_replays_a_rollout(self):
        from torchrl_multicalf import GeometricRelax

        policy = MultiCALFModule(
            ConstantActor([1.0]),
            LinearValue([1.0, 0.2]),
            ConstantActor([-1.0]),
            LinearValue([0.3, 0.0]),
            relax=GeometricRelax(1.0, 0.8),
            nu=0.01,
            seed=2,
            coin_key="observation_and_index",
        )
        env = TransformedEnv(MockEnv([4, 6]), Compose(InitTracker(), policy.make_tensordict_primer()))
        ro = env.rollout(10, policy, break_when_any_done=False)
        td = policy.initial_state([2])
        for t in range(10):
            td["observation"] = ro["observation"][:, t]
            td["is_init"] = ro["is_init"][:, t]  # the episodes restart where the rollout's did
            td = policy(td)
            assert torch.equal(td["action"], ro["action"][:, t]), t
            assert torch.equal(td["next", "multicalf", "v_dagger_base"], ro["next", "multicalf", "v_dagger_base"][:, t])
            td = policy.next_state(td)
        assert ro["multicalf", "use_base"].any() and not ro["multicalf", "use_base"].all()

    def test_initial_state(self):
        td = make_policy().initial_state([3], dtype=torch.float64)
        assert td["is_init"].tolist() == [[True]] * 3
        assert td["multicalf", "v_dagger_base"].dtype == torch.float64 and td["multicalf", "step"].dtype == torch.int64

    def test_next_state_before_a_call(self):
        policy = make_policy()
        with pytest.raises(KeyError, match=r"MultiCALFModule.next_state: \('next', 'multicalf'\) not found"):
            policy.next_state(policy.initial_state([1]))
