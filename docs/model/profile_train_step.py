"""Where one training step's time goes (issue 32, lever 4), on a config's own data and batches.

    python docs/model/profile_train_step.py CONFIG.toml [THREADS] [STEPS]

Builds the run as `gdn train` does (`gdn_train.train._setup`, its output folder a temporary one),
then times each part of `gdn_train.train._step` on the same batches: drawing the batch, its
tensors (PointNet++ groups, cached per view after the first draw), the encoder's forward alone,
the whole loss, the backward pass, Adam and the EMA. Medians over the steps after the first
five; the groups' cache is warmed on the same draws first, so "tensors" is the steady state a
long run sees.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time

import numpy as np
import torch

from gdn_train import train
from gdn_train.config import load_config


def main(config: str, threads: int = 2, steps: int = 30) -> None:
    cfg = load_config(config)
    tc = dataclasses.replace(cfg.train, out=tempfile.mkdtemp(), threads=threads)
    cfg = dataclasses.replace(cfg, train=tc)
    run = train._setup(cfg, "cpu")
    net = run.model
    batches = [run.sampler.sample(run.rng) for _ in range(steps)]
    for b in batches:  # the groups of every view drawn: the steady state of a long run
        train.batch_to_tensors(b, run.cfg.model, run.cache, run.device)
    parts: dict[str, list[float]] = {
        k: [] for k in ("tensors", "encoder forward", "loss (forward)", "backward", "adam", "ema")
    }
    for step, b in enumerate(batches, start=1):
        t = [time.perf_counter()]
        batch = train.batch_to_tensors(b, run.cfg.model, run.cache, run.device)
        t.append(time.perf_counter())
        with torch.no_grad():
            net.encoder(batch.points, *batch.groups)
        t.append(time.perf_counter())
        loss = net(batch, run.torch_gen)
        t.append(time.perf_counter())
        run.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        t.append(time.perf_counter())
        run.optimiser.step()
        t.append(time.perf_counter())
        run.ema.update(run.model, step)
        t.append(time.perf_counter())
        if step > 5:
            for name, a, z in zip(parts, t[:-1], t[1:], strict=True):
                parts[name].append(1000.0 * (z - a))
    start = time.perf_counter()
    for _ in range(10):
        run.sampler.sample(run.rng)
    draw = 100.0 * (time.perf_counter() - start)
    print(
        f"{config}: {tc.objects_per_batch} objects × {tc.grasps_per_object} grasps a batch,"
        f" {threads} thread(s), medians of {steps - 5} steps"
    )
    print(f"  {'draw the batch':16s} {draw:7.1f} ms")
    total = draw
    for name, values in parts.items():
        median = float(np.median(values))
        if name != "encoder forward":  # inside the loss's forward
            total += median
        print(f"  {name:16s} {median:7.1f} ms")
    print(f"  {'step':16s} {total:7.1f} ms")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]))
