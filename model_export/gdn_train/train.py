"""`gdn train CONFIG`: the training loop for GDN and its two baselines.

1. batches of B objects × G successful grasps, one random view per object (`gdn_data.loader`),
   PointNet++ neighbourhoods from `gdn_core.pointnet_groups` (cached per view);
2. the loss of the model's kind (`GraspTrainer.loss`): GDN's E‖ε − ε_θ(G_i, i, c)‖² over both
   parts, GDN-Euclidean's on [t, 6D], or the CVAE's L2 reconstruction + 1e-2 KL;
3. Adam (3e-4), an EMA of the weights (what is exported), checkpoints every `checkpoint_every`
   steps and at the end; a rerun with the same `out` resumes from the last checkpoint, bit-for-bit
   the same as an uninterrupted run on the same device;
4. a loss curve (PNG) and a held-out loss on fixed test-split batches at each checkpoint.

`train.init_from` starts a run from another run's checkpoint (its weights and EMA, a fresh Adam
and this config's schedule from step 0): a second cycle of training; the new run records which
checkpoint (sha256) and how many steps it started from, and so does its exported model.

SIGTERM or SIGINT (a single process) makes the loop checkpoint after its current step and
raise `TrainingInterruptedError`, so no step is lost and a rerun continues from there (`gdn
train` then exits 128 + the signal's number: `gdn train … && gdn export …` exports no partial run).

Several GPUs or hosts: run it under `torchrun` (e.g. `torchrun --nproc_per_node 4 -m
gdn_train.train CONFIG`); each rank draws its own batches and DistributedDataParallel averages the
gradients, so the effective batch is world_size × B objects.
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from gdn_core.digest import file_sha256
from gdn_core.pointnet_groups import pointnet_groups
from gdn_core.schedule import cosine_schedule
from gdn_data.evaluator_data import evaluator_data_record
from gdn_data.loader import GraspBatch, GraspBatchSampler, ObjectRecord, load_records
from gdn_train import diffusion as tdiff
from gdn_train.config import Config, ModelConfig, TrainConfig
from gdn_train.network import PointNetEncoder, build_generator
from gdn_train.records import (
    dataset_record,
    extra_hashes,
    extra_training_records,
    same_catalogue,
    sensor_training_records,
    with_generator_successes,
)
from gdn_train.so3 import rotmat_to_sixd

CHECKPOINT = "checkpoint.pt"
TORCH_STATE = "torch_state.pt"  # an exported model's torch weights (`gdn_train.reference`)


@dataclass
class BatchTensors:
    """A training batch as tensors, normalised: points (B, P, 3), 4 index tensors, poses (B·G)."""

    points: Tensor
    groups: tuple[Tensor, Tensor, Tensor, Tensor]
    t0: Tensor  # (B·G, 3) translation / scale
    R0: Tensor  # (B·G, 3, 3)
    grasps_per_object: int


class GroupCache:
    """PointNet++ indices per (object, sensor, view): a view's cloud never changes, so build
    them once (sensor: the preset of a sensor copy's view, None for a rendered one)."""

    def __init__(self, cfg: ModelConfig):
        self.levels = cfg.grouping_levels()
        self._cache: dict[tuple[str, str | None, int], list[np.ndarray]] = {}

    def get(
        self, object_id: str, view: int, points_model: np.ndarray, sensor: str | None = None
    ) -> list[np.ndarray]:
        key = (object_id, sensor, view)
        if key not in self._cache:
            groups = pointnet_groups(points_model, self.levels)
            # int16 holds every index (< 1024 points) at a quarter of the memory
            self._cache[key] = [a.astype(np.int16) for pair in groups for a in pair]
        return self._cache[key]


def batch_to_tensors(
    batch: GraspBatch, cfg: ModelConfig, cache: GroupCache, device: torch.device
) -> BatchTensors:
    """Normalise a `GraspBatch` (model frame, metres) into the network's inputs."""
    scale = cfg.translation_scale
    sensors = batch.sensors or [None] * len(batch.object_ids)
    per_view = [
        cache.get(oid, int(v), batch.points[b], sensor)
        for b, (oid, v, sensor) in enumerate(
            zip(batch.object_ids, batch.view_indices, sensors, strict=True)
        )
    ]
    groups = tuple(
        torch.as_tensor(np.stack([g[k] for g in per_view]).astype(np.int64), device=device)
        for k in range(4)
    )
    B, G = batch.T_model_hand.shape[:2]
    T = batch.T_model_hand.reshape(B * G, 4, 4)
    return BatchTensors(
        points=torch.as_tensor(batch.points / scale, dtype=torch.float32, device=device),
        groups=groups,
        t0=torch.as_tensor(T[:, :3, 3] / scale, dtype=torch.float32, device=device),
        R0=torch.as_tensor(T[:, :3, :3], dtype=torch.float32, device=device),
        grasps_per_object=G,
    )


class GraspTrainer(nn.Module):
    """Encoder + grasp network; `forward` is the loss of the model's kind (one DDP module)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = PointNetEncoder(cfg)
        self.generator = build_generator(cfg)
        self._schedule = cosine_schedule(cfg.num_diffusion_steps)
        self._schedule_tensors: dict[torch.device, tdiff.ScheduleTensors] = {}

    def schedule_on(self, device: torch.device) -> tdiff.ScheduleTensors:
        """The schedule's tensors on device, copied there once (not once per step)."""
        cache = self._schedule_tensors
        if device not in cache:
            cache[device] = tdiff.schedule_to_tensors(self._schedule, device=device)
        return cache[device]

    def forward(self, batch: BatchTensors, generator: torch.Generator | None = None) -> Tensor:
        z_p = self.encoder(batch.points, *batch.groups)
        z_p = z_p.repeat_interleave(batch.grasps_per_object, dim=0)
        n = len(batch.t0)
        device = batch.t0.device
        if self.cfg.kind == "cvae":
            grasp = torch.cat([batch.R0.reshape(n, 9), batch.t0], dim=-1)
            mu, logvar = self.generator.encode(grasp, z_p)
            noise = torch.randn(mu.shape, generator=generator, device=device)
            recon = self.generator.decode(mu + torch.exp(0.5 * logvar) * noise, z_p)
            target = torch.cat([batch.t0, rotmat_to_sixd(batch.R0)], dim=-1)
            rec = ((recon - target) ** 2).sum(-1).mean()
            kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(-1)).mean()
            return rec + self.cfg.kl_weight * kl
        i = torch.randint(
            1, self.cfg.num_diffusion_steps + 1, (n,), generator=generator, device=device
        )
        sched = self.schedule_on(device)
        if self.cfg.kind == "euclidean":
            x0 = torch.cat([batch.t0, rotmat_to_sixd(batch.R0)], dim=-1)
            eps = torch.randn(x0.shape, generator=generator, device=device)
            ab = sched.alpha_bars[i].unsqueeze(-1)
            x_i = ab.sqrt() * x0 + (1 - ab).sqrt() * eps
            return ((self.generator(x_i, i, z_p) - eps) ** 2).sum(-1).mean()
        # GDN: SO(3) × R³ diffusion, ε = [ε_t, ε_R]
        t_i, R_i, eps = tdiff.forward_noise(batch.t0, batch.R0, i, sched, generator)
        grasp = torch.cat([R_i.reshape(n, 9), t_i], dim=-1)
        return tdiff.diffusion_loss(self.generator(grasp, i, z_p), eps)


class EMA:
    """Exponential moving average of a module's parameters (buffers copied)."""

    def __init__(self, module: nn.Module, decay: float):
        self.decay = decay
        self.module = copy.deepcopy(module).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, module: nn.Module, step: int) -> None:
        # warm-up (as in common EMA implementations): early averages forget the random init
        decay = min(self.decay, (1 + step) / (10 + step))
        for e, p in zip(self.module.parameters(), module.parameters(), strict=True):
            e.mul_(decay).add_(p.detach(), alpha=1 - decay)


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: no CUDA device is available")
    return torch.device(name)


def _dist_info() -> tuple[int, int, int]:
    """(rank, local_rank, world_size) from torchrun's environment; (0, 0, 1) otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0")), world


def plot_losses(history: list[tuple[int, float, float | None]], path: Path) -> None:
    """Training loss (raw and smoothed) and held-out loss against the step → PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([h[0] for h in history])
    loss = np.array([h[1] for h in history])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, loss, alpha=0.3, label="train (per log interval)")
    if len(loss) >= 5:
        k = max(1, len(loss) // 20)
        smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
        ax.plot(steps[k - 1 :], smooth, label=f"train, moving mean of {k}")
    held = [(s, v) for s, _, v in history if v is not None]
    if held:
        ax.plot(*zip(*held, strict=True), "o-", label="held-out (test split, EMA)")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _held_out_batches(records: list[ObjectRecord], cfg: Config, seed: int) -> list[GraspBatch]:
    if not records:
        return []
    sampler = GraspBatchSampler(
        records,
        cfg.train.objects_per_batch,
        cfg.train.grasps_per_object,
        table_points=cfg.model.table_points,
    )
    rng = np.random.default_rng(seed + 10_000)
    return [sampler.sample(rng) for _ in range(2)]


class TrainingInterruptedError(Exception):
    """A signal stopped the run after it saved a checkpoint; rerun the same config to resume."""

    def __init__(self, signum: int, step: int, out: Path):
        super().__init__(
            f"{signal.Signals(signum).name} at step {step}: checkpoint saved in {out}; "
            "rerun to resume"
        )
        self.signum, self.step = signum, step


class _StopRequest:
    """Records SIGTERM / SIGINT instead of dying mid-step. Only in a single process's main thread:
    DDP ranks would stop at different steps, so under torchrun the signals keep their default."""

    def __init__(self, enabled: bool):
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}
        if enabled and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._record)

    def _record(self, signum: int, frame: Any) -> None:
        self.signum = signum

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


@dataclass
class _Run:
    """What `train` sets up once: the config, where it runs, its data and what it trains."""

    cfg: Config
    rank: int
    local_rank: int
    world: int
    device: torch.device
    out: Path
    dataset: dict[str, Any]  # what the exported model records about its data (`dataset_record`)
    sampler: GraspBatchSampler
    held_out: list[GraspBatch]
    cache: GroupCache
    model: GraspTrainer
    optimiser: torch.optim.Optimizer
    ema: EMA
    rng: np.random.Generator  # this rank's batches
    torch_gen: torch.Generator  # this rank's noise

    @property
    def tc(self) -> TrainConfig:
        return self.cfg.train


@dataclass
class _Progress:
    """How far the run has come: what a checkpoint saves beside the weights and RNG states."""

    step: int = 0
    elapsed: float = 0.0  # seconds of training, over every run of this out
    history: list[tuple[int, float, float | None]] = field(default_factory=list)
    init: dict[str, Any] | None = None  # the run this one started from (train.init_from)


def train(cfg: Config, device_name: str = "auto", progress: bool = True) -> Path:
    """Train (or resume) cfg; returns the output folder holding checkpoint.pt and loss.png."""
    run = _setup(cfg, device_name)  # 1. device, processes, data, model, optimiser, EMA
    state = _resume(run)  # 2. the checkpoint's state, an init_from start, or step 0
    net: nn.Module = run.model
    if run.world > 1:  # wrapped once the weights are final: DDP broadcasts rank 0's
        from torch.nn.parallel import DistributedDataParallel

        device_ids = [run.local_rank] if run.device.type == "cuda" else None
        net = DistributedDataParallel(run.model, device_ids=device_ids)

    # 3. the loop
    tc = run.tc
    desc, disable = f"train {cfg.model.kind}", not progress or run.rank
    bar = tqdm(total=tc.steps, initial=state.step, desc=desc, disable=disable)
    running, running_n = 0.0, 0
    start = time.perf_counter() - state.elapsed
    stop = _StopRequest(enabled=run.world == 1)
    while state.step < tc.steps:
        running += _step(run, net, state.step)
        running_n += 1
        state.step += 1
        state.elapsed = time.perf_counter() - start
        bar.update(1)
        if state.step % tc.log_every == 0 or state.step == tc.steps:
            state.history.append((state.step, running / running_n, None))
            bar.set_postfix(loss=f"{running / running_n:.4f}")
            running, running_n = 0.0, 0
        out_of_time = tc.max_minutes is not None and state.elapsed > 60.0 * tc.max_minutes
        stopping = out_of_time or stop.signum is not None
        if state.step % tc.checkpoint_every == 0 or state.step == tc.steps or stopping:
            _checkpoint(run, state)  # 4. checkpoint.pt, loss.png, history.json
        if stopping:
            break
    bar.close()
    stop.restore()
    if stop.signum is not None:
        raise TrainingInterruptedError(stop.signum, state.step, run.out)
    if run.world > 1:
        import torch.distributed as dist

        # every rank past its last step (rank 0 may still be writing the checkpoint) before the
        # group goes: a rank that tore gloo down while another still held its pair aborted
        # ("terminate called without an active exception", seen once under load in CI)
        dist.barrier()
        dist.destroy_process_group()
    return run.out


def _setup(cfg: Config, device_name: str) -> _Run:
    """The device and process group, the output folder, the data (and the record of it the
    exported model will carry), and a fresh model, Adam, EMA and this rank's RNGs."""
    tc = cfg.train
    rank, local_rank, world = _dist_info()
    device = _resolve_device(device_name)
    if world > 1:
        import torch.distributed as dist

        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if tc.threads:
        torch.set_num_threads(tc.threads)
    out = Path(tc.out)
    out.mkdir(parents=True, exist_ok=True)

    dataset = dataset_record(Path(tc.data))
    train_records = load_records(Path(tc.data), split="train")
    if tc.extra_data:
        dataset["extra"] = [dataset_record(Path(root)) for root in tc.extra_data]
        train_records += extra_training_records(
            Path(tc.data), [Path(r) for r in tc.extra_data], tc.extra_data_split
        )
    if not train_records:
        raise ValueError(f"{tc.data} has no training objects")
    sensor_records = []
    if tc.sensor_data:
        dataset["sensor"] = [dataset_record(Path(root)) for root in tc.sensor_data]
        sensor_records = sensor_training_records(Path(tc.data), [Path(r) for r in tc.sensor_data])
    if tc.onpolicy_data:
        dataset["onpolicy"] = [evaluator_data_record(Path(root)) for root in tc.onpolicy_data]
        train_records, sensor_records, added = with_generator_successes(
            Path(tc.data),
            train_records,
            sensor_records,
            [Path(r) for r in tc.onpolicy_data],
            tc.onpolicy_sources,
        )
        dataset["onpolicy_grasps_added"] = added
    sampler = GraspBatchSampler(
        train_records,
        tc.objects_per_batch,
        tc.grasps_per_object,
        tc.roll_augmentation,
        cfg.model.table_points,
        tc.floating_share,
        sensor_records,
        tc.sensor_share,
    )
    # the held-out batches stay unrolled: the loss on views like the service's
    held_out = _held_out_batches(load_records(Path(tc.data), split="test"), cfg, tc.seed)

    torch.manual_seed(tc.seed)  # the model's initial weights
    model = GraspTrainer(cfg.model).to(device)
    return _Run(
        cfg=cfg,
        rank=rank,
        local_rank=local_rank,
        world=world,
        device=device,
        out=out,
        dataset=dataset,
        sampler=sampler,
        held_out=held_out,
        cache=GroupCache(cfg.model),
        model=model,
        optimiser=torch.optim.Adam(model.parameters(), lr=tc.learning_rate),
        ema=EMA(model, tc.ema_decay),
        rng=np.random.default_rng([tc.seed, rank]),
        torch_gen=torch.Generator(device=device).manual_seed(tc.seed * 1000 + rank),
    )


def _resume(run: _Run) -> _Progress:
    """Continue from out's checkpoint (checked to be this config's, on as many processes and
    the same data) with its weights, Adam, RNG states and progress; else start a new run, from
    train.init_from's weights where it names a start."""
    cfg, tc = run.cfg, run.tc
    ckpt_path = run.out / CHECKPOINT
    if not ckpt_path.exists():
        if tc.init_from is None:
            return _Progress()
        # a new run: start from the other run's weights
        init = _start_from(Path(tc.init_from), cfg, run.dataset, run.model, run.ema, run.device)
        return _Progress(init=init)
    ckpt = torch.load(ckpt_path, map_location=run.device, weights_only=False)
    if _resume_key(ckpt["config"]) != _resume_key(cfg.to_dict()):
        raise ValueError(f"{ckpt_path} was trained with another config; use another out")
    _check_learning_rates_so_far(ckpt["config"]["train"], tc, ckpt["step"])
    if ckpt["world_size"] != run.world:
        raise ValueError(
            f"{ckpt_path} was trained on {ckpt['world_size']} processes, this run has {run.world}"
            " (the per-rank random streams would not continue)"
        )
    if ckpt["dataset"]["hash"] != run.dataset["hash"] or extra_hashes(ckpt["dataset"]) != (
        extra_hashes(run.dataset)
    ):
        raise ValueError(f"{tc.data} or extra_data changed since {ckpt_path} was written")
    if extra_hashes(ckpt["dataset"], "sensor") != extra_hashes(run.dataset, "sensor"):
        raise ValueError(f"train.sensor_data changed since {ckpt_path} was written")
    if extra_hashes(ckpt["dataset"], "onpolicy") != extra_hashes(run.dataset, "onpolicy"):
        raise ValueError(f"train.onpolicy_data changed since {ckpt_path} was written")
    run.model.load_state_dict(ckpt["model"])
    run.ema.module.load_state_dict(ckpt["ema"])
    run.optimiser.load_state_dict(ckpt["optimiser"])
    run.rng.bit_generator.state = ckpt["numpy_rng"][run.rank]
    run.torch_gen.set_state(ckpt["torch_rng"][run.rank].cpu())
    return _Progress(
        step=ckpt["step"], elapsed=ckpt["elapsed_s"], history=ckpt["history"], init=ckpt.get("init")
    )


def _step(run: _Run, net: nn.Module, step: int) -> float:
    """One update, the `step`-th: a batch, its loss, the gradients (averaged over the ranks by
    DDP), Adam at this step's learning rate, the EMA; returns the loss."""
    batch = batch_to_tensors(run.sampler.sample(run.rng), run.cfg.model, run.cache, run.device)
    loss = net(batch, run.torch_gen)
    run.optimiser.zero_grad(set_to_none=True)
    loss.backward()
    for group in run.optimiser.param_groups:
        group["lr"] = run.tc.learning_rate_at(step)
    run.optimiser.step()
    run.ema.update(run.model, step)
    return float(loss.detach())


def _checkpoint(run: _Run, state: _Progress) -> None:
    """Rank 0 writes checkpoint.pt (atomically), loss.png and history.json, the last history
    entry with the EMA's held-out loss; every rank hands in its RNG states."""
    states = _gather_rng_states(run.rng, run.torch_gen, run.world)
    if run.rank != 0:
        return
    held = _held_out_loss(
        run.ema.module, run.held_out, run.cfg.model, run.cache, run.device, run.tc.seed
    )
    history = state.history
    if history:
        history[-1] = (history[-1][0], history[-1][1], held)
    tmp = run.out / f".{CHECKPOINT}.tmp"
    torch.save(
        {
            "config": run.cfg.to_dict(),  # the last run's: steps and max_minutes may grow
            "model": run.model.state_dict(),
            "ema": run.ema.module.state_dict(),
            "optimiser": run.optimiser.state_dict(),
            "numpy_rng": states[0],
            "torch_rng": states[1],
            "step": state.step,
            "elapsed_s": state.elapsed,
            "history": history,
            "device": str(run.device),
            "world_size": run.world,
            "dataset": run.dataset,
            "torch_version": torch.__version__,
            "init": state.init,
        },
        tmp,
    )
    os.replace(tmp, run.out / CHECKPOINT)
    plot_losses(history, run.out / "loss.png")
    (run.out / "history.json").write_text(json.dumps(history))


def _start_from(
    path: Path, cfg: Config, dataset: dict[str, Any], model: nn.Module, ema: EMA, device
) -> dict[str, Any]:
    """Load train.init_from's weights and EMA into `model` and `ema`; returns what the new run
    records about it (its file's sha256, its steps and wall time, and what it started from)."""
    if path.is_dir():
        start = _exported_start(path, device)
        path = path / TORCH_STATE
    elif path.is_file():
        start = torch.load(path, map_location=device, weights_only=False)
    else:
        raise ValueError(f"train.init_from: {path} is not a checkpoint file or a model folder")
    if not same_network(start["config"]["model"], cfg.to_dict()["model"]):
        raise ValueError(f"train.init_from: {path} is another model ([model] differs)")
    same_bytes = start["dataset"]["hash"] == dataset["hash"]
    if not same_bytes and not same_catalogue(start["dataset"], Path(dataset["path"])):
        raise ValueError(
            f"train.init_from: {path} was trained on dataset {start['dataset']['hash'][:12]} "
            f"({start['dataset']['name']}), another catalogue or split than this run's "
            f"{dataset['hash'][:12]}"
        )
    model.load_state_dict(start["model"])
    ema.module.load_state_dict(start["ema"])
    return {
        "path": str(path),
        "sha256": file_sha256(path),
        # the same catalogue and split, regenerated: the shards' bytes may differ across
        # machines (PyBullet and the ray caster round differently)
        "dataset_hash": start["dataset"]["hash"],
        "same_dataset_bytes": same_bytes,
        "steps": int(start["step"]),
        "wall_time_s": float(start["elapsed_s"]),
        "config": start["config"],
        "init": start.get("init"),
    }


def same_network(start: dict[str, Any], model: dict[str, Any]) -> bool:
    """Whether a start's [model] has this run's weights: the same config up to table_points
    (what the input points hold, not the network's shape; a start from before the field
    existed has none)."""

    def network(d: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in d.items() if k != "table_points"}

    return network(start) == network(model)


def _exported_start(model_dir: Path, device) -> dict[str, Any]:
    """An exported model folder as a start: its torch_state.pt's EMA weights (for the weights
    and the EMA alike) and what its metadata.json says of its training."""
    weights, meta = model_dir / TORCH_STATE, model_dir / "metadata.json"
    if not weights.is_file() or not meta.is_file():
        raise ValueError(
            f"train.init_from: {model_dir} is not an exported model folder "
            f"(it needs {TORCH_STATE} and metadata.json)"
        )
    state = torch.load(weights, map_location=device, weights_only=False)
    metadata = json.loads(meta.read_text())
    training = metadata["training"]
    return {
        "config": state["config"],
        "model": state["ema"],
        "ema": state["ema"],
        "step": training["steps"],
        "elapsed_s": training["wall_time_s"],
        "dataset": metadata["dataset"],
        "init": training.get("init"),
    }


def _resume_key(config: dict) -> dict:
    """The part of a config a resumed run must share: all but how long to train."""
    # how long to train (and when to cool down: `_check_learning_rates_so_far`), how often to log
    # or save, and where the run lives (a run folder may be moved): free to change between runs
    free = (
        "steps",
        "lr_decay_start",
        "max_minutes",
        "threads",
        "checkpoint_every",
        "log_every",
        "out",
    )
    train = {k: v for k, v in config["train"].items() if k not in free}
    return {"model": config["model"], "train": train}


def _check_learning_rates_so_far(trained: dict[str, Any], tc: TrainConfig, step: int) -> None:
    """A resumed run may change steps and lr_decay_start only where the learning rates of the
    `step` updates already made stay what they were (so it ends where one straight run would)."""
    before = TrainConfig(  # a run from before lr_decay_start existed had a constant rate
        learning_rate=trained["learning_rate"],
        steps=trained["steps"],
        lr_decay_start=trained.get("lr_decay_start"),
    )
    changed = next(
        (s for s in range(step) if before.learning_rate_at(s) != tc.learning_rate_at(s)), None
    )
    if changed is not None:
        raise ValueError(
            f"the run has made {step} updates, and from update {changed} on this config's "
            f"learning rates differ from the ones it was trained with (steps {before.steps}, "
            f"lr_decay_start {before.lr_decay_start}); keep those, or use another out"
        )


def _gather_rng_states(
    rng: np.random.Generator, torch_gen: torch.Generator, world: int
) -> tuple[list, list]:
    """Every rank's RNG states (for an exact resume), collected on all ranks."""
    mine = (rng.bit_generator.state, torch_gen.get_state())
    if world == 1:
        return [mine[0]], [mine[1]]
    import torch.distributed as dist

    gathered: list = [None] * world
    dist.all_gather_object(gathered, mine)
    return [g[0] for g in gathered], [g[1] for g in gathered]


@torch.no_grad()
def _held_out_loss(
    model: GraspTrainer,
    batches: list[GraspBatch],
    cfg: ModelConfig,
    cache: GroupCache,
    device: torch.device,
    seed: int,
) -> float | None:
    """Mean loss of the EMA model on fixed test-split batches with fixed noise."""
    if not batches:
        return None
    gen = torch.Generator(device=device).manual_seed(seed + 20_000)
    losses = [float(model(batch_to_tensors(b, cfg, cache, device), gen)) for b in batches]
    return float(np.mean(losses)) if all(math.isfinite(v) for v in losses) else float("nan")


def main() -> None:
    """Entry point for torchrun: `python -m gdn_train.train CONFIG [DEVICE]`."""
    import sys

    from gdn_train.config import load_config

    if len(sys.argv) not in (2, 3):
        raise SystemExit("usage: python -m gdn_train.train CONFIG [DEVICE]")
    train(load_config(sys.argv[1]), sys.argv[2] if len(sys.argv) == 3 else "auto")


if __name__ == "__main__":
    main()
