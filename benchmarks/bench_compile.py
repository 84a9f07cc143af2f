"""Does `torch.compile` (inductor) make the training steps faster on this CPU?

Each of the three training steps of `bench_roofline.py` (Stage I, `pretrain`, Stage II, at the
`cpu` profile's sizes) runs side by side in one process: as the stages run it (eager) and with
its network compiled (`nn.Module.compile()`, inductor, the default mode). Printed per step: the
first compiled step's time (compilation included), the median time of a whole step (data, forward,
backward, AdamW) of each after warm-up, and their ratio; above 1 the compiled step is faster.
A step that fails to compile is reported as such, with the error's first line.

Run: `python benchmarks/bench_compile.py [--threads 1] [--steps 6] [--precision auto|fp32|bf16]`.
"""

from __future__ import annotations

import statistics
import time

import torch

from bench_roofline import Step, step_arguments, training_steps
from shapepose.runtime import autocast, resolve_dtype, set_threads
from shapepose.train.schedule import make_optimizer


def step_times(step: Step, dtype: torch.dtype | None, steps: int) -> tuple[float, float]:
    """The first step's seconds and the median of ``steps`` later ones (after one more warm-up)."""
    optimizer = make_optimizer(step.model, lr=1e-4, weight_decay=0.05)
    times = []
    for _ in range(steps + 2):
        tic = time.perf_counter()
        inputs = step.data()
        with autocast(torch.device("cpu"), dtype):
            loss = step.forward(*inputs)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - tic)
    return times[0], statistics.median(times[2:])


def main() -> None:
    args = step_arguments(__doc__).parse_args()
    set_threads(args.threads)
    dtype = resolve_dtype(args.precision, torch.device("cpu"))
    print(f"precision {'bf16' if dtype == torch.bfloat16 else 'fp32'}, {args.threads} thread(s), "
          f"batch {args.batch}\n")
    print("| step | eager ms | compiled: first step s | compiled ms | speed-up |\n|---|---|---|---|---|")
    for build in training_steps(args):
        torch.manual_seed(0)
        eager = build()
        _, eager_s = step_times(eager, dtype, args.steps)
        torch.manual_seed(0)
        compiled = build()
        compiled.model.compile()
        try:
            first_s, compiled_s = step_times(compiled, dtype, args.steps)
        except Exception as exc:  # noqa: BLE001 - any compiler failure is the finding
            print(f"| {eager.name} | {eager_s * 1e3:.0f} | fails: "
                  f"{str(exc).strip().splitlines()[0][:80]} | – | – |", flush=True)
            continue
        print(f"| {eager.name} | {eager_s * 1e3:.0f} | {first_s:.1f} | {compiled_s * 1e3:.0f} | "
              f"{eager_s / compiled_s:.2f}x |", flush=True)
        torch._dynamo.reset()


if __name__ == "__main__":
    main()
