"""The rule alone (``multicalf_step``), eager against ``torch.compile``, side by side in one process.

Run: ``python benchmarks/bench_rule_compile.py``. Prints, per batch size (1 and 64), the first-call
compile time, whether the compiled outputs equal the eager ones exactly, and the median per-call
time of each (1 thread, 2,000 calls per round, 5 interleaved rounds). Inductor's CPU backend needs a
C++ compiler.
"""

from __future__ import annotations

import statistics
import time

import torch

from torchrl_multicalf.functional import multicalf_step
from torchrl_multicalf.schedules import GeometricRelax

RELAX = GeometricRelax(0.8, 0.99)


def rule(action_base, action_alt, value_base, value_alt, is_init, step, base_count, vdb, vda, vbi, uniform):
    return multicalf_step(
        action_base=action_base,
        action_alt=action_alt,
        value_base=value_base,
        value_alt=value_alt,
        is_init=is_init,
        step=step,
        base_count=base_count,
        v_dagger_base=vdb,
        v_dagger_alt=vda,
        value_base_init=vbi,
        rho_fn=RELAX,
        uniform=uniform,
        nu=0.01,
    )


def inputs(batch: int) -> tuple[torch.Tensor, ...]:
    one = (batch, 1)
    return (
        torch.randn(batch, 3),
        torch.randn(batch, 3),
        torch.randn(one),
        torch.randn(one),
        torch.rand(one) < 0.1,
        torch.randint(0, 9, one),
        torch.randint(0, 9, one),
        torch.randn(one),
        torch.randn(one),
        torch.randn(one),
        torch.rand(one),
    )


def time_it(fn, args, iters: int) -> float:
    t0 = time.perf_counter()
    for _ in range(iters):
        fn(*args)
    return (time.perf_counter() - t0) / iters


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    compiled = torch.compile(rule, dynamic=False)
    print(f"torch {torch.__version__}, threads=1")
    header = ["batch", "compile (s)", "exact", "eager (us)", "compiled (us)", "eager/compiled"]
    print(" ".join(f"{h:>14}" for h in header))
    with torch.no_grad():
        for batch in (1, 64):
            args = inputs(batch)
            t0 = time.perf_counter()
            out = compiled(*args)
            first = time.perf_counter() - t0
            exact = all(torch.equal(a, b) for a, b in zip(rule(*args), out, strict=True))
            eager, comp = [], []
            for _ in range(5):
                eager.append(time_it(rule, args, 2000))
                comp.append(time_it(compiled, args, 2000))
            e, c = statistics.median(eager) * 1e6, statistics.median(comp) * 1e6
            row = (batch, f"{first:.1f}", str(exact), f"{e:.1f}", f"{c:.1f}", f"{e / c:.2f}")
            print(" ".join(f"{v:>14}" for v in row))


if __name__ == "__main__":
    main()
