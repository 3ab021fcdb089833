"""The paper's training procedure, on any locodata dataset.

Each *epoch* samples ``batch`` whole episodes (``Loader.sample()``: padded to the longest, with
masks), then walks time forward in chunks of ``tbptt`` (= T_u, 20) steps; after every chunk it takes
an Adam step on the masked adaptive loss and truncates BPTT by detaching the carried state. During
the first ``warmup`` (50) epochs the state is reset after every update. Observations are
normalised with the dataset's global statistics, which are stored in the run.

The chunk is evaluated in parallel (:meth:`GroqLoco.forward_chunk`); rows whose episode has ended
are dropped from later chunks (the batch is ordered longest first), which changes nothing on the
valid steps the loss sees.

Example:
    >>> from locodata.bc import TrainConfig, train
    >>> report = train(TrainConfig(data="pool/", out="runs/a", steps=2000))   # doctest: +SKIP
"""

from __future__ import annotations

import copy
import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from locodata.bc import checkpoint as ck
from locodata.bc.training import distributed as dd
from locodata.bc.training.config import FIXED_ON_RESUME, TrainConfig, TrainReport
from locodata.bc.training.epoch import EpochBatch, sample_windows, train_on_batch, train_on_windows
from locodata.bc.training.holdout import action_mse, mean_action_mse
from locodata.bc.training.loss import AdaptiveLoss
from locodata.bc.training.network import GroqLoco, GroqLocoConfig
from locodata.bc.training.oversampling import WindowWeights
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import manifest_sha256
from locodata.dataset.stats import CONSTANT_STD, compute_stats, layout_normalization
from locodata.errors import LocoDataError, SelectionError
from locodata.format.layouts import get_layout

ProgressFn = Callable[[dict[str, Any]], None]


#: epochs averaged (frame-weighted) into the report's ``loss_last``
RECENT_EPOCHS = 10


#: the TrainConfig fields that select a part of the dataset
SELECTION_FIELDS = ("robot", "terrain", "skill", "success")


def _select(ds: Any, cfg: TrainConfig) -> Any:
    kw = {k: getattr(cfg, k) for k in SELECTION_FIELDS if getattr(cfg, k) is not None}
    for k in ("robot", "terrain", "skill"):
        if k in kw:
            kw[k] = [v for v in str(kw[k]).split(",") if v]
    sub = ds.select(**kw) if kw else ds
    if sub.num_episodes == 0:
        what = ", ".join(f"{k}={v}" for k, v in kw.items()) or "all"
        raise SelectionError(f"{ds.uri}: no episodes match the selection ({what})")
    return sub


class Trainer:
    """One training run (see the module docstring); :func:`train` is the usual entry point."""

    def __init__(self, cfg: TrainConfig, *, resume: bool = False) -> None:

        self.out = Path(cfg.out)
        self.resumed_from = 0
        if resume:
            cfg = self._resume_config(cfg)
        elif (self.out / ck.TRAINER_NAME).exists():
            raise LocoDataError(f"{self.out}: already holds a training run; pass --resume to"
                                " continue it or choose another --out")
        self.cfg = cfg
        if cfg.world_size > 1:
            import torch.distributed as dist  # noqa: PLC0415 - torch (the bc extra)

            if not dist.is_available() or not dist.is_initialized():
                raise LocoDataError(f"world_size={cfg.world_size} needs an initialised"
                                    " torch.distributed process group (e.g. under torchrun)")
        if cfg.threads:
            torch.set_num_threads(int(cfg.threads))
        self.layout = get_layout(cfg.layout)
        if cfg.robot_encoding and "robot_encoding" not in [t.feature for t in self.layout.terms]:
            raise SelectionError(f"layout '{cfg.layout}' has no robot_encoding term")
        ds = _select(open_dataset(cfg.data), cfg)
        self.val_ds = None
        if cfg.val_fraction > 0:
            val, train_ds = ds.split(cfg.val_fraction, seed=cfg.seed)
            if train_ds.num_episodes == 0 or val.num_episodes == 0:
                raise SelectionError(f"{cfg.data}: {ds.num_episodes} episode(s) cannot be split"
                                     f" with val_fraction={cfg.val_fraction}")
            self.val_ds, ds = val, train_ds
        narrowed = cfg.val_fraction > 0 or any(getattr(cfg, k) is not None
                                               for k in SELECTION_FIELDS)
        # a selection or split shares its pool's stats.json: normalise with the training
        # episodes' own statistics (held-out episodes must not shape the inputs)
        self.stats = (compute_stats(ds) if narrowed or ds.stats is None else ds.stats)
        if resume:  # the normalisation the run started with (stored with the run)
            self.stats = self._resume_stats(ds)
        self.loader = dd.rank_loader(ds, layout=self.layout, stats=self.stats, batch=cfg.batch,
                                     seed=cfg.seed, rank=cfg.rank, world_size=cfg.world_size)
        self.ds = ds
        self.window_weights = (WindowWeights(ds, cfg.oversample_level_changes, cfg.tbptt)
                               if cfg.oversample_level_changes > 1.0 else None)
        norm = layout_normalization(self.layout, self.stats)
        self.obs_mean = np.concatenate([norm[t.label][0] for t in self.layout.terms])
        self.obs_std = np.concatenate([norm[t.label][1] for t in self.layout.terms])
        self.obs_names = self.layout.names(ds.features)
        spec = ds.features["action"]
        self.action_names = list(spec.names or [str(i) for i in range(spec.width)])
        self.model_config = GroqLocoConfig.from_dict({
            **cfg.model, "obs_dim": self.loader.obs_dim, "action_dim": self.loader.action_dim,
            "window": cfg.window,
        })
        torch.manual_seed(cfg.seed)
        self.device = torch.device(cfg.device)
        self.model = GroqLoco(self.model_config).to(self.device)
        self.loss_fn = AdaptiveLoss(self.model_config.action_dim, cfg.delta).to(self.device)
        self.params = list(self.model.parameters()) + list(self.loss_fn.parameters())
        self.averager = (dd.GradientAverager(self.params, self.device) if cfg.world_size > 1
                         else None)
        self.names = {id(p): n for n, p in self.named_parameters()}
        self.opt = torch.optim.Adam(self.params, lr=cfg.lr)
        self.epoch = self.updates = self.frames = 0
        self.seconds = 0.0
        # loss and frames of the last epochs (the report's loss_last, kept across a resume)
        self.recent: list[dict[str, float]] = []
        self.loss_first: float | None = None
        if resume:
            self._load_checkpoint()
            dd.optimizer_state_to(self.opt, self.device)
        elif cfg.rank == 0:
            self._write_static()

    # ------------------------------------------------------------------------ persistence
    def named_parameters(self):
        yield from (("model." + n, p) for n, p in self.model.named_parameters())
        yield from (("loss." + n, p) for n, p in self.loss_fn.named_parameters())

    def _resume_config(self, cfg: TrainConfig) -> TrainConfig:
        if not (self.out / ck.TRAINER_NAME).exists():
            raise LocoDataError(f"{self.out}: nothing to resume (no {ck.TRAINER_NAME})")
        stored = TrainConfig.from_dict(ck.read_json(ck.check_run_dir(self.out) / ck.CONFIG_NAME)
                                       ["train"])
        changed = [k for k in FIXED_ON_RESUME if getattr(stored, k) != getattr(cfg, k)]
        if changed:
            diffs = ", ".join(f"{k}: {getattr(stored, k)!r} -> {getattr(cfg, k)!r}"
                              for k in changed)
            raise LocoDataError(f"{self.out}: cannot resume with a different {diffs}")
        return cfg

    def _resume_stats(self, ds: Any) -> Any:
        stored = ck.read_json(self.out / ck.CONFIG_NAME).get("dataset", {})
        now = {"episodes": int(ds.num_episodes), "frames": int(ds.num_frames)}
        was = {k: stored.get(k) for k in now}
        if was != now:
            raise LocoDataError(
                f"{self.out}: the training data changed since this run started ({was['episodes']}"
                f" episodes / {was['frames']} frames, now {now['episodes']} / {now['frames']});"
                " resume on the same data, or start a new run")
        return ck.read_json(self.out / ck.STATS_NAME)

    def _write_static(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        ck.write_json(self.out / ck.CONFIG_NAME, self.run_config())
        ck.write_json(self.out / ck.LAYOUT_NAME, self.layout.to_dict())
        ck.write_json(self.out / ck.STATS_NAME, self.stats)
        (self.out / ck.METRICS_NAME).write_text("")

    def run_config(self) -> dict[str, Any]:
        robots = sorted(set(self.ds.robot_ids.tolist()))
        return {
            "format": ck.RUN_FORMAT, "version": ck.RUN_VERSION,
            "model": self.model_config.to_dict(), "train": self.cfg.to_dict(),
            "layout": self.layout.to_dict(), "obs_names": self.obs_names,
            "features": {name: self.ds.features[name].model_dump(mode="json", exclude_none=True)
                         for name in self.layout.features},
            "action_feature": "action", "action_names": self.action_names,
            "dataset": {"uri": str(self.cfg.data), "episodes": int(self.ds.num_episodes),
                        "frames": int(self.ds.num_frames), "robots": robots,
                        "val_episodes": int(self.val_ds.num_episodes) if self.val_ds else 0,
                        "manifest_sha256": manifest_sha256(self.ds)},
        }

    def save(self) -> None:
        """Checkpoint weights, optimizer and progress (rank 0 only)."""
        if self.cfg.rank != 0:
            return
        ck.keep_previous_checkpoint(self.out)
        meta = {"epoch": str(self.epoch)}
        weights = {n: p for n, p in self.named_parameters()}
        weights["obs_mean"] = torch.from_numpy(self.obs_mean.astype(np.float32))
        weights["obs_std"] = torch.from_numpy(self.obs_std.astype(np.float32))
        ck.save_tensors(self.out / ck.WEIGHTS_NAME, weights, meta)
        ck.save_tensors(self.out / ck.OPTIMIZER_NAME, ck.optimizer_tensors(self.opt, self.names),
                        meta)
        ck.write_json(self.out / ck.TRAINER_NAME, {
            "epoch": self.epoch, "updates": self.updates, "frames": self.frames,
            "seconds": self.seconds, "loss_first": self.loss_first,
            "recent": self.recent[-RECENT_EPOCHS:],
        })

    def _read_checkpoint(self, suffix: str = "") -> tuple[dict, dict, dict] | None:
        """(progress, weights, optimizer state) of one checkpoint set, None if inconsistent."""
        files = [self.out / (n + suffix) for n in ck.CHECKPOINT_FILES]
        if not all(f.exists() for f in files):
            return None
        prog = ck.read_json(files[2])
        weights, wmeta = ck.load_tensors(files[0])
        opt_state, ometa = ck.load_tensors(files[1])
        if wmeta.get("epoch") != str(prog["epoch"]) or ometa.get("epoch") != str(prog["epoch"]):
            return None
        return prog, weights, opt_state

    def _load_checkpoint(self) -> None:
        found = self._read_checkpoint()
        if found is None:  # the last save died half-way: the one before it
            found = self._read_checkpoint(ck.PREVIOUS_SUFFIX)
            if found is None:
                raise LocoDataError(f"{self.out}: checkpoint files disagree on the epoch"
                                    " (interrupted save) and no previous checkpoint is kept;"
                                    " the run cannot be resumed")
            warnings.warn(f"{self.out}: the last checkpoint save was interrupted; resuming from"
                          f" the previous one (epoch {found[0]['epoch']})", stacklevel=2)
            if self.cfg.rank == 0:  # the run's files are one consistent checkpoint again
                ck.restore_previous_checkpoint(self.out)
        prog, weights, opt_state = found
        params = dict(self.named_parameters())
        missing = sorted(set(params) - set(weights))
        if missing:
            raise LocoDataError(f"{self.out / ck.WEIGHTS_NAME}: missing tensors {missing[:3]}")
        with torch.no_grad():
            for n, p in params.items():
                p.copy_(weights[n])
        ck.restore_optimizer(self.opt, opt_state, self.names)
        self.epoch, self.updates = int(prog["epoch"]), int(prog["updates"])
        self.frames, self.seconds = int(prog["frames"]), float(prog["seconds"])
        self.loss_first = prog.get("loss_first")
        self.recent = [{"loss": float(m["loss"]), "frames": int(m["frames"])}
                       for m in prog.get("recent", [])]
        self.resumed_from = self.epoch
        if self.cfg.rank == 0:
            _trim_metrics(self.out / ck.METRICS_NAME, self.epoch)

    # ---------------------------------------------------------------------------- training
    def train_epoch(self, batch: Any = None) -> dict[str, Any]:
        """Sample one batch and train on it (chunk by chunk, or one window update under
        ``sampling="windows"``); returns the epoch's metrics.

        Args:
            batch: train on this loader ``Batch`` instead of sampling one (e.g.
                :func:`locodata.bc.training.distributed.global_batch` to replay a distributed run).
        """
        cfg = self.cfg
        t0 = time.perf_counter()
        warm = cfg.sampling == "episodes" and self.epoch < cfg.warmup
        lr = cfg.lr_at(self.epoch)
        for group in self.opt.param_groups:
            group["lr"] = lr
        rng = dd.epoch_rng(cfg.seed, self.epoch, cfg.rank)
        if cfg.sampling == "windows":
            if batch is not None:
                raise LocoDataError("train_epoch(batch=...) replays episode batches; this run"
                                    " samples windows")
            windows = sample_windows(self.loader, rng, windows=cfg.batch, burn_in=cfg.burn_in,
                                     tbptt=cfg.tbptt, weights=self.window_weights)
            res = train_on_windows(self.model, self.loss_fn, self.opt,
                                   dd.batch_to(EpochBatch.from_loader(windows), self.device),
                                   burn_in=cfg.burn_in, tbptt=cfg.tbptt)
        else:
            res = self._train_episodes(self.loader.sample(rng) if batch is None else batch, warm)
        self.updates += res.updates
        frames = res.frames
        dt = time.perf_counter() - t0
        self.epoch += 1
        self.frames += frames
        self.seconds += dt
        loss_mean = res.loss_sum / max(frames, 1)
        if self.loss_first is None:
            self.loss_first = loss_mean
        return {
            "epoch": self.epoch, "updates": self.updates, "loss": loss_mean,
            "action_mse": res.mse_sum / max(frames, 1), "frames": frames,
            "frames_per_s": frames / dt if dt > 0 else 0.0, "seconds": dt,
            "sigma": self.loss_fn.sigma.tolist(), "warmup": warm, "lr": lr,
        }

    def _train_episodes(self, batch: Any, warm: bool) -> Any:
        """The paper's epoch on a loader batch of whole episodes (all ranks together)."""
        cfg = self.cfg
        batch = dd.batch_to(EpochBatch.from_loader(batch), self.device)
        n_steps = int(batch.lengths.max())
        if self.averager is not None:
            n_steps = dd.all_reduce_max(n_steps, self.device)
            self.averager.plan(batch, cfg.tbptt, n_steps)
        res = train_on_batch(self.model, self.loss_fn, self.opt, batch, tbptt=cfg.tbptt,
                             warm=warm, n_steps=n_steps, before_step=self.averager)
        if self.averager is not None:  # metrics of the global batch, on every rank
            res.loss_sum, res.mse_sum, total = dd.all_reduce_sum(
                [res.loss_sum, res.mse_sum, res.frames], self.device)
            res.frames = int(round(total))
        return res

    def fit(self, progress: ProgressFn | None = None) -> TrainReport:
        """Train up to ``cfg.steps`` epochs, checkpointing; returns the final report."""
        cfg = self.cfg
        log_file = self.out / ck.METRICS_NAME
        start: dict[str, Any] | None = None
        try:
            while self.epoch < cfg.steps:
                start = self._epoch_start_state()
                m = self.train_epoch()
                start = None
                self.recent = [*self.recent[-(RECENT_EPOCHS - 1):],
                               {"loss": m["loss"], "frames": m["frames"]}]
                if progress is not None:
                    progress(m)
                if cfg.rank == 0 and (self.epoch % cfg.log_every == 0 or self.epoch == cfg.steps):
                    with open(log_file, "a") as f:
                        f.write(_json_line(m))
                if self.epoch % cfg.save_every == 0 and self.epoch < cfg.steps:
                    self.save()
        except KeyboardInterrupt:
            if start is not None:  # mid-epoch: save the state the epoch started from
                self._restore_epoch_start(start)
            self.save()
            raise
        self.save()
        return self.report()

    def _epoch_start_state(self) -> dict[str, Any]:
        """Weights and optimiser state before an epoch's updates (an interrupted epoch is
        undone, so the checkpoint matches its epoch count and the resume redoes it exactly)."""
        return {"model": copy.deepcopy(self.model.state_dict()),
                "loss": copy.deepcopy(self.loss_fn.state_dict()),
                "opt": copy.deepcopy(self.opt.state_dict())}

    def _restore_epoch_start(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.loss_fn.load_state_dict(state["loss"])
        self.opt.load_state_dict(state["opt"])

    def report(self) -> TrainReport:
        """The final report (``loss_last``: the last :data:`RECENT_EPOCHS` epochs)."""
        last = self.recent[-RECENT_EPOCHS:]
        loss_last = (sum(m["loss"] * m["frames"] for m in last)
                     / max(sum(m["frames"] for m in last), 1)) if last else float("nan")
        rep = TrainReport(
            run=str(self.out), epochs=self.epoch, updates=self.updates, frames=self.frames,
            seconds=self.seconds, frames_per_s=self.frames / max(self.seconds, 1e-9),
            loss_first=float(self.loss_first if self.loss_first is not None else float("nan")),
            loss_last=float(loss_last), sigma=self.loss_fn.sigma.tolist(),
            action_names=self.action_names, resumed_from=self.resumed_from,
            constant_inputs=[n for n, sd in zip(self.obs_names, self.obs_std, strict=True)
                             if sd <= CONSTANT_STD],
        )
        if self.val_ds is not None:
            model = self.model if self.device.type == "cpu" else copy.deepcopy(self.model).cpu()
            rep.val_action_mse = action_mse(model, self.val_ds, self.layout, self.stats,
                                            chunk=self.cfg.tbptt)
            train_mean = self.loader.columns["action"].mean(0)
            rep.val_baseline_mse = mean_action_mse(self.val_ds, train_mean)
        if self.cfg.rank == 0:
            ck.write_json(self.out / ck.REPORT_NAME, rep.to_dict())
        return rep


def _trim_metrics(path: Path, epoch: int) -> None:
    """Drop metric lines past the checkpoint's epoch (logged before a crash, redone now)."""

    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    kept = [ln for ln in lines if ln.strip() and json.loads(ln).get("epoch", 0) <= epoch]
    if len(kept) != len(lines):
        path.write_text("".join(kept))


def _json_line(m: dict[str, Any]) -> str:

    return json.dumps(m) + "\n"


def train(cfg: TrainConfig, *, resume: bool = False,
          progress: ProgressFn | None = None) -> TrainReport:
    """Train (or resume) a GRoQ-LoCO policy; writes ``cfg.out`` and returns the report."""
    return Trainer(cfg, resume=resume).fit(progress)


__all__ = ["Trainer", "train"]
