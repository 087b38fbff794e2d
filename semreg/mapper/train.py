"""Training of the mapper: seeded, shuffled, resumable, data-parallel under ``torchrun``.

A run folder holds ``config.json`` (the MapperConfig, the TrainConfig and the dataset it
read), ``state.pt`` (weights, optimiser, epoch, history: rewritten atomically after every
epoch, so ``resume=True`` continues from the last finished one), ``history.json`` and, at
the end, ``mapper.pt`` (a checkpoint :class:`~semreg.mapper.NeuralMapper` loads).

Every epoch is a fresh seeded permutation of all training items (views of all houses mixed).
Under ``torchrun --nproc_per_node N`` each process takes every N-th item of the same
permutation with a per-process batch of ``batch_size // N`` and gradients are averaged
(gloo on CPU, NCCL on GPUs), so the global batch and the loss curve match one process.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from semreg._io import atomic_path, atomic_write_json
from semreg.errors import MapperError
from semreg.mapper.checkpoint import save_mapper_checkpoint
from semreg.mapper.config import MapperConfig, TrainConfig
from semreg.mapper.data import MapperDataset, MapperLoss, class_weights, visible_class_counts
from semreg.mapper.model import RegionMapperNet

__all__ = ["TrainResult", "load_classifier_for", "train_mapper"]

log = logging.getLogger(__name__)
_STATE_VERSION = 1


@dataclass
class TrainResult:
    """What a run produced: the checkpoint path, per-epoch history and timing."""

    checkpoint: Path
    history: list[dict[str, Any]] = field(default_factory=list)
    samples_per_second: float = float("nan")
    world_size: int = 1


def load_classifier_for(config: MapperConfig) -> Any:
    """The classifier a config injects (None when it injects nothing)."""
    if not config.injects:
        return None
    from semreg.classify.model import RegionClassifier

    return RegionClassifier.from_pretrained(config.classifier_checkpoint)


def _dist() -> tuple[int, int]:
    """(rank, world size) of a torchrun launch, initialising the process group once."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size()


def _device(rank: int) -> torch.device:
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local % torch.cuda.device_count())
        return torch.device("cuda", local % torch.cuda.device_count())
    return torch.device("cpu")


def _run_config(config: MapperConfig, train: TrainConfig, data: Path) -> dict[str, Any]:
    from semreg.data.manifest import load_manifest

    manifest = load_manifest(data)
    return {
        "mapper": json.loads(config.model_dump_json()),
        "train": json.loads(train.model_dump_json()),
        "data": {"root": str(data), "config_hash": manifest.config_hash},
    }


def _prepare_folder(out: Path, run_cfg: dict[str, Any], resume: bool) -> dict[str, Any] | None:
    """Check the run folder; return the saved state when resuming (None for a fresh run)."""
    cfg_path = out / "config.json"
    if cfg_path.exists():
        if not resume:
            raise MapperError(f"{out} already holds a mapper run; pass resume=True (--resume)")
        saved = json.loads(cfg_path.read_text())
        if saved != run_cfg:
            raise MapperError(f"{out} holds a run of another config; use a fresh folder")
        state_path = out / "state.pt"
        return (
            torch.load(state_path, map_location="cpu", weights_only=False)
            if state_path.exists()
            else None
        )
    if out.exists() and any(out.iterdir()):
        raise MapperError(f"{out} is not empty and holds no mapper run")
    return None


def train_mapper(
    data: str | Path,
    out: str | Path,
    config: MapperConfig | None = None,
    train: TrainConfig | None = None,
    *,
    resume: bool = False,
    progress: bool = True,
    export: str | Path | None = None,
    half: bool = True,
) -> TrainResult:
    """Train a mapper on dataset ``data`` into run folder ``out`` (module docstring).

    ``export`` additionally writes the final checkpoint there (e.g. the shipped asset);
    ``half`` stores its weights as float16. Returns the run's :class:`TrainResult`.
    """
    config = config or MapperConfig()
    train = train or TrainConfig()
    data, out = Path(data), Path(out)
    rank, world = _dist()
    if train.batch_size % world:
        raise MapperError(f"batch_size {train.batch_size} is not divisible by {world} processes")
    run_cfg = _run_config(config, train, data)
    # Rank 0 alone checks and claims the folder (the others would find its config.json and
    # refuse it); they read the same saved state once it has.
    state = None
    if rank == 0:
        state = _prepare_folder(out, run_cfg, resume)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "config.json", run_cfg)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
        if rank != 0 and resume and (out / "state.pt").exists():
            state = torch.load(out / "state.pt", map_location="cpu", weights_only=False)
    device = _device(rank)

    ds = MapperDataset(
        data, "train", image_size=config.image_size, noise=train.noise, seed=train.seed
    )
    trainval = MapperDataset(data, "train-val", image_size=config.image_size)
    weights = torch.from_numpy(class_weights(visible_class_counts(data), train.class_weight_power))
    net = RegionMapperNet(config, load_classifier_for(config))
    if train.init is not None and state is None:
        _load_init(net, Path(train.init))
    net = net.to(device)
    loss_fn = MapperLoss(weights, train.occluded_weight, train.anticipation_weight).to(device)
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=train.lr, weight_decay=train.weight_decay)
    n_items = len(ds) if train.items_per_epoch is None else min(len(ds), train.items_per_epoch)
    per_rank = train.batch_size // world
    steps_per_epoch = max(1, math.ceil(n_items / train.batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=train.lr, total_steps=train.epochs * steps_per_epoch, pct_start=0.15
    )
    history: list[dict[str, Any]] = []
    start_epoch = 0
    if state is not None:
        if state.get("version") != _STATE_VERSION:
            raise MapperError(f"{out}/state.pt is of another version; use a fresh folder")
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        sched.load_state_dict(state["sched"])
        history = list(state["history"])
        start_epoch = int(state["epoch"]) + 1
    model: torch.nn.Module = net
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(net)
    seen, t_train = 0, 0.0
    for epoch in range(start_epoch, train.epochs):
        ds.set_epoch(epoch)
        perm = np.random.default_rng([train.seed, epoch]).permutation(len(ds))[:n_items]
        mine = perm[rank::world]
        # The loader draws its worker base seed from a generator; ours keeps it off the
        # caller's global torch RNG.
        gen = torch.Generator().manual_seed(train.seed * 1000 + epoch)
        loader = DataLoader(
            Subset(ds, mine.tolist()),
            batch_size=per_rank,
            shuffle=False,
            num_workers=train.num_workers,
            generator=gen,
            drop_last=False,
        )
        model.train()
        sums = {"loss": 0.0, "explored": 0.0, "occupancy": 0.0, "region": 0.0}
        n_batches = 0
        bar = _bar(loader, f"mapper epoch {epoch + 1}/{train.epochs}", progress and rank == 0)
        t0 = time.perf_counter()
        for batch in bar:
            batch = {k: v.to(device) for k, v in batch.items()}
            geo, reg = model(batch["rgb"], batch["depth"])
            loss, parts = loss_fn(geo, reg, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched.last_epoch + 1 < sched.total_steps:
                sched.step()
            sums["loss"] += float(loss.detach())
            for k, v in parts.items():
                sums[k] += v
            n_batches += 1
            seen += int(batch["rgb"].shape[0])
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{sums['loss'] / n_batches:.3f}")
        t_train += time.perf_counter() - t0
        row: dict[str, Any] = {
            "epoch": epoch,
            **{k: v / max(n_batches, 1) for k, v in sums.items()},
        }
        if rank == 0:
            from semreg.mapper.evaluate import evaluate_network

            row.update({f"trainval_{k}": v for k, v in evaluate_network(net, trainval).items()})
            history.append(row)
            with atomic_path(out / "state.pt") as tmp:
                torch.save(
                    {
                        "version": _STATE_VERSION,
                        "epoch": epoch,
                        "model": net.state_dict(),
                        "optim": opt.state_dict(),
                        "sched": sched.state_dict(),
                        "history": history,
                    },
                    tmp,
                )
            atomic_write_json(out / "history.json", history)
            log.info("epoch %d: %s", epoch, row)
    rate = seen * world / t_train if t_train > 0 else float("nan")
    ckpt = out / "mapper.pt"
    if rank == 0:
        meta = {"run": run_cfg, "history": history, "samples_per_second": rate, "world_size": world}
        save_mapper_checkpoint(ckpt, net.cpu(), meta=meta, half=False)
        if export is not None:
            save_mapper_checkpoint(export, net.cpu(), meta=meta, half=half)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return TrainResult(checkpoint=ckpt, history=history, samples_per_second=rate, world_size=world)


def _load_init(net: RegionMapperNet, path: Path) -> None:
    """Copy a checkpoint's weights into ``net``; MapperError unless its config is the same."""
    from semreg.mapper.checkpoint import load_mapper_checkpoint

    init, _ = load_mapper_checkpoint(path)
    # The initialisation seed is moot when the weights come from a checkpoint.
    if init.config.model_copy(update={"seed": 0}) != net.config.model_copy(update={"seed": 0}):
        raise MapperError(f"{path} holds a mapper of another config; cannot start from it")
    net.load_state_dict(init.state_dict())


def _bar(it: Any, desc: str, enabled: bool) -> Any:
    if not enabled:
        return it
    from tqdm.auto import tqdm

    return tqdm(it, desc=desc, leave=False, dynamic_ncols=True)
