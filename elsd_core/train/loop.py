"""The training loop: one step of the joint detector + descriptor loss, epochs with a
step-decay learning rate, validation by sAP^10, checkpoints (``last.pt``, ``best.pt``) that
resume exactly, a JSONL metrics log and a PNG of the curves.

Run folder layout: ``config.yaml``, ``metrics.jsonl``, ``last.pt``, ``best.pt``, ``curves.png``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import signal
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from elsd_core.model.checkpoint import read_checkpoint, save_checkpoint
from elsd_core.model.config import same_architecture, to_dict
from elsd_core.model.elsd import ELSD
from elsd_core.train import distributed as dist
from elsd_core.train.config import TrainConfig, config_from_dict, save_train_config
from elsd_core.train.data import build_datasets, collate, validation_samples
from elsd_core.train.step import TrainStep


@dataclass
class TrainState:
    """Where a run is; saved in every checkpoint."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0
    best_sap10: float = -1.0
    history: list = field(default_factory=list)


def learning_rate(cfg: TrainConfig, epoch: int) -> float:
    """Step decay: lr x gamma^(number of milestones reached)."""
    return cfg.optim.lr * cfg.optim.gamma ** sum(epoch >= m for m in cfg.optim.milestones)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Inside the block SIGTERM raises KeyboardInterrupt (main thread only; elsewhere a
    no-op), so a killed run saves its state like a Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


TRAINED_PARTS: dict[str, tuple[str, ...] | None] = {
    "all": None,
    "heads": ("midpoint", "centerness", "geometry", "offset", "descriptor", "pooling"),
    "descriptor": ("descriptor", "pooling"),
}
"""``TrainConfig.train_parts`` -> the top-level modules of ELSD that train (None: all)."""


class Trainer:
    """Trains ``ELSD(cfg.model)`` into ``run_dir``; ``resume`` continues from ``last.pt``."""

    def __init__(
        self,
        cfg: TrainConfig,
        run_dir: str | Path,
        resume: bool = False,
        device: str = "cpu",
        progress: bool = True,
        on_epoch: Callable[[dict], None] | None = None,
    ) -> None:
        """``on_epoch(summary)``: called in the main process after each epoch (and its
        validation) with ``epoch`` (1-based, as in metrics.jsonl), ``epochs``, ``step``,
        ``loss`` (the mean total loss of the epoch's steps), ``samples_per_s``,
        ``seconds`` and the validation's ``val_sAP10`` etc. when it ran."""
        self.on_epoch = on_epoch
        self.run_dir = Path(run_dir)
        self.ctx = dist.setup(device)
        self.device = self.ctx.device
        self.state = TrainState()
        ckpt = None
        if resume:
            ckpt = read_checkpoint(self.run_dir / "last.pt")
            cfg = config_from_dict(ckpt["train_config"])
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.model = ELSD(cfg.model).to(self.device)
        if cfg.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        if cfg.init_from and ckpt is None:
            from elsd_core.model.checkpoint import load_model, resolve_model

            init, init_cfg, _ = load_model(resolve_model(cfg.init_from))
            if not same_architecture(init_cfg, cfg.model):
                raise ValueError(
                    f"init_from {cfg.init_from}: its network differs from this "
                    f"run's (only input size, aspect, length_norm and decoding "
                    f"may differ)"
                )
            keep = {k: v for k, v in init.state_dict().items() if not k.startswith(tuple(cfg.init_skip))}
            self.model.load_state_dict(keep, strict=not cfg.init_skip)
        elif cfg.init_backbone and ckpt is None:
            from elsd_core.model.mlsd import init_backbone_from_mlsd

            init_backbone_from_mlsd(self.model, cfg.init_backbone)
        self._freeze(cfg)
        self.optimizer = torch.optim.Adam(
            [p for p in self.model.parameters() if p.requires_grad],
            lr=cfg.optim.lr,
            weight_decay=cfg.optim.weight_decay,
        )
        if ckpt is not None:
            self.model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ckpt["model"].items()})
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.state = TrainState(**ckpt["state"])
            torch.set_rng_state(ckpt["torch_rng"])
        self.ddp_step = dist.wrap(TrainStep(self.model, cfg, self.device), self.ctx)
        self.train_set = build_datasets(cfg)
        self.val_source, self.val_count = validation_samples(cfg) if cfg.val_every else (None, 0)
        self.progress = progress and self.ctx.is_main
        if self.ctx.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_train_config(cfg, self.run_dir / "config.yaml")

    def step_losses(self, batch: dict, epoch: int) -> dict[str, torch.Tensor]:
        """Loss terms of one batch (see ``TrainStep``); ``total`` is optimised."""
        return self.ddp_step(batch, epoch)

    # ---------------------------------------------------------------- epochs
    def _loader(self, epoch: int, start_step: int) -> torch.utils.data.DataLoader:
        cfg = self.cfg
        self.train_set.set_epoch(epoch)
        n = len(self.train_set)
        if self.train_set.fresh_per_epoch:
            order = np.arange(n)
        else:
            order = np.random.default_rng([cfg.seed, epoch]).permutation(n)
        order = order[self.ctx.rank :: self.ctx.world_size]  # each process its own shard
        bs = cfg.optim.batch_size
        order = order[start_step * bs : len(order) // bs * bs]
        return torch.utils.data.DataLoader(
            self.train_set,
            batch_size=bs,
            sampler=order.tolist(),
            collate_fn=collate,
            num_workers=cfg.data.workers,
            drop_last=True,
        )

    def steps_per_epoch(self) -> int:
        return len(self.train_set) // self.ctx.world_size // self.cfg.optim.batch_size

    def fit(self, max_steps: int | None = None) -> TrainState:
        """Train until ``cfg.optim.epochs`` (or ``max_steps`` more steps). Ctrl-C or SIGTERM
        (what job schedulers and ``kill`` send) saves ``last.pt`` and raises
        KeyboardInterrupt."""
        with _sigterm_as_interrupt():
            return self._fit(max_steps)

    def _fit(self, max_steps: int | None) -> TrainState:
        from elsd_core.train.progress import TrainProgress

        cfg, st = self.cfg, self.state
        steps_done = 0
        unlogged = None  # the last step's record when log_every skipped it
        bar = TrainProgress(self.progress, cfg.optim.epochs, self.steps_per_epoch())
        try:
            with bar:
                while st.epoch < cfg.optim.epochs:
                    lr = learning_rate(cfg, st.epoch)
                    for g in self.optimizer.param_groups:
                        g["lr"] = lr
                    self._train_mode()
                    bar.start_epoch(st.epoch, st.step_in_epoch)
                    t0, epoch_steps, epoch_loss = time.perf_counter(), 0, 0.0
                    for batch in self._loader(st.epoch, st.step_in_epoch):
                        losses = self.step_losses(batch, st.epoch)
                        self.optimizer.zero_grad(set_to_none=True)
                        losses["total"].backward()
                        if cfg.optim.grad_clip > 0:
                            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip)
                        self.optimizer.step()
                        st.step_in_epoch += 1
                        st.global_step += 1
                        steps_done += 1
                        epoch_steps += 1
                        record = {k: float(v.detach()) for k, v in losses.items()}
                        st.history.append(record["total"])
                        epoch_loss += record["total"]
                        rate = (
                            cfg.optim.batch_size
                            * self.ctx.world_size
                            * epoch_steps
                            / max(time.perf_counter() - t0, 1e-9)
                        )
                        bar.advance(record, rate)
                        # "epoch" counts from 1 (the bar's "epoch 1/N"); validation
                        # records carry the number of the epoch they follow
                        unlogged = {
                            "step": st.global_step,
                            "epoch": st.epoch + 1,
                            "lr": lr,
                            "world_size": self.ctx.world_size,
                            "samples_per_s": rate,
                            **record,
                        }
                        if st.global_step % cfg.log_every == 0:
                            self._log(unlogged)
                            unlogged = None
                        if max_steps is not None and steps_done >= max_steps:
                            self.save("last")
                            return st
                    st.epoch += 1
                    st.step_in_epoch = 0
                    val = {}
                    if cfg.val_every and st.epoch % cfg.val_every == 0:
                        val = self.validate()
                    self.save("last")
                    if self.on_epoch is not None and self.ctx.is_main:
                        secs = time.perf_counter() - t0
                        self.on_epoch(
                            {
                                "epoch": st.epoch,
                                "epochs": cfg.optim.epochs,
                                "step": st.global_step,
                                "loss": epoch_loss / epoch_steps if epoch_steps else float("nan"),
                                "samples_per_s": cfg.optim.batch_size
                                * self.ctx.world_size
                                * epoch_steps
                                / max(secs, 1e-9),
                                "seconds": secs,
                                **{f"val_{k}": v for k, v in val.items()},
                            }
                        )
        except KeyboardInterrupt:
            self.save("last")
            raise
        finally:
            # Every stop (end, --max-steps, Ctrl-C, error) logs the last step, so even a
            # run shorter than log_every has a metrics.jsonl and a curves.png.
            if unlogged is not None:
                self._log(unlogged)
            if self.ctx.is_main:
                from elsd_core.train.progress import plot_curves

                try:
                    plot_curves(self.run_dir / "metrics.jsonl", self.run_dir / "curves.png")
                except Exception as e:
                    warnings.warn(f"curves.png not written: {type(e).__name__}: {e}", stacklevel=2)
        return st

    @torch.no_grad()
    def validate(self) -> dict:
        """sAP on the validation images, exactly as ``elsd eval`` scores a model: whole
        images at the model's input size (aspect kept for keep_aspect models), lines in
        original pixels, refined if ``val_refine``. Main process only."""
        from elsd_core.evaluation.metrics.sap import SAPAccumulator
        from elsd_core.inference.detector import Detector

        metrics = {}
        if self.ctx.is_main and self.val_count:
            m = self.cfg.model
            config = dataclasses.replace(
                m,
                decode=dataclasses.replace(
                    m.decode, refine=dataclasses.replace(m.decode.refine, enabled=self.cfg.val_refine)
                ),
            )
            detector = Detector.from_network(self.model, config)
            acc = SAPAccumulator()
            for i in range(self.val_count):
                image, lines = self.val_source(i)
                out = detector.detect(image)
                acc.add(out["lines"], out["scores"], lines, (image.shape[1], image.shape[0]))
            res = acc.compute()
            metrics = {k: res[k] for k in ("sAP5", "sAP10", "sAP15", "msAP")}
            self._log(
                {
                    "step": self.state.global_step,
                    "epoch": self.state.epoch,
                    **{f"val_{k}": v for k, v in metrics.items()},
                }
            )
            if metrics["sAP10"] > self.state.best_sap10:
                self.state.best_sap10 = metrics["sAP10"]
                self.save("best")
        dist.barrier(self.ctx)
        return metrics

    def _freeze(self, cfg: TrainConfig) -> None:
        """Stop the gradients of the parts that ``cfg.train_parts`` leaves as they are."""
        if cfg.train_parts not in TRAINED_PARTS:
            raise ValueError(f"train_parts must be one of {', '.join(TRAINED_PARTS)}, not {cfg.train_parts!r}")
        if cfg.train_parts == "descriptor" and not cfg.model.descriptor:
            raise ValueError("train_parts=descriptor needs a model with the descriptor branch")
        trained = TRAINED_PARTS[cfg.train_parts]
        if trained is not None:
            for name, p in self.model.named_parameters():
                p.requires_grad_(name.split(".", 1)[0] in trained)

    def _train_mode(self) -> None:
        """Train mode, except frozen parts, whose BatchNorm statistics must not move."""
        self.model.train()
        trained = TRAINED_PARTS[self.cfg.train_parts]
        if trained is not None:
            for name, module in self.model.named_children():
                if name not in trained:
                    module.eval()

    # ---------------------------------------------------------------- files
    def save(self, name: str) -> Path | None:
        """Write ``<run_dir>/<name>.pt`` (main process only)."""
        if not self.ctx.is_main:
            return None
        st = self.state
        return save_checkpoint(
            self.run_dir / f"{name}.pt",
            self.model,
            self.cfg.model,
            train_config=to_dict(self.cfg),
            optimizer=self.optimizer.state_dict(),
            state={
                "epoch": st.epoch,
                "step_in_epoch": st.step_in_epoch,
                "global_step": st.global_step,
                "best_sap10": st.best_sap10,
                "history": list(st.history[-1000:]),
            },
            torch_rng=torch.get_rng_state(),
        )

    def _log(self, record: dict) -> None:
        if self.ctx.is_main:
            with open(self.run_dir / "metrics.jsonl", "a") as f:
                f.write(
                    json.dumps(
                        {
                            k: (round(v, 6) if isinstance(v, float) and math.isfinite(v) else v)
                            for k, v in record.items()
                        }
                    )
                    + "\n"
                )
