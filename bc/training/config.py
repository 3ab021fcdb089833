"""What a training run depends on (:class:`TrainConfig`) and what it reports (:class:`TrainReport`).

Both are stored in the run directory (``config.json["train"]``, ``report.json``); the procedure
that uses them is :mod:`locodata.bc.training.trainer`.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from locodata.errors import LocoDataError

LR_SCHEDULES = ("constant", "cosine")
SAMPLINGS = ("episodes", "windows")

#: options a resumed run takes from the stored run unless given anew
RESUMABLE = ("batch", "window", "tbptt", "warmup", "lr", "lr_schedule", "lr_final", "sampling",
             "burn_in", "oversample_level_changes", "seed", "layout", "val_fraction", "robot",
             "terrain", "skill", "save_every", "log_every", "model", "success", "robot_encoding")
# changing these on --resume would make the run something else
FIXED_ON_RESUME = ("data", "batch", "window", "tbptt", "warmup", "lr", "lr_schedule", "lr_final",
                   "sampling", "burn_in", "oversample_level_changes", "seed", "layout",
                   "robot_encoding", "delta", "model", "robot", "terrain", "skill", "success",
                   "val_fraction", "world_size")


@dataclass
class TrainConfig:
    """Everything a training run depends on (stored as ``config.json["train"]``).

    Attributes:
        data: dataset directory or URL.
        out: the run directory to write.
        steps: epochs to train (one epoch = one sampled batch, as in the paper).
        batch: episodes per batch (B).
        window: attention window W for both histories.
        tbptt: steps per update and BPTT truncation (T_u).
        warmup: epochs during which the state is reset after every update (E_w).
        lr: Adam learning rate (the paper's constant rate, or the start of the schedule).
        lr_schedule: ``"constant"`` (the paper) or ``"cosine"``: epoch e of ``steps`` trains at
            ``lr_final + (lr - lr_final) * (1 + cos(pi * e / steps)) / 2``. On the stair crawl's
            non-periodic data it lowers the held-out action MSE; with a constant rate the
            epoch-to-epoch MSE swings (docs/bc.md#learning-rate-schedule).
        lr_final: the cosine schedule's last rate.
        sampling: ``"episodes"`` (the paper: an epoch walks ``batch`` whole episodes forward in
            chunks of ``tbptt``, an update per chunk) or ``"windows"``: an epoch is *one*
            update on ``batch`` windows at random episodes and offsets, each ``burn_in`` frames
            run without gradient to fill the histories and the GRU, then ``tbptt`` trained
            frames. Updates are then nearly independent draws instead of a walk through time
            (docs/bc.md#window-sampling). ``warmup`` does not apply (every window starts from an
            empty state). One process only.
        burn_in: frames before each window's trained part (default ``window``; a multiple of
            ``tbptt``).
        oversample_level_changes: window sampling: draw windows in which a foot changes level
            (crosses a riser) this many times as often (1: plain; needs ``foot_ground_height``;
            :mod:`locodata.bc.training.oversampling`).
        seed: sampling and initialisation seed.
        layout: observation layout name.
        robot_encoding: append the robot encoding (appendix-B ablation; layout ``groq57_robot``).
        delta: adaptive-loss δ.
        model: model overrides (``emb_dim``, ``heads``, ``gru_hidden``, ``mlp_hidden``, ...).
        robot, terrain, skill, success: train on this selection of the dataset only.
        val_fraction: hold out this fraction of episodes; the report gives their action MSE.
        save_every: epochs between checkpoints.
        log_every: epochs between metric lines.
        threads: torch CPU threads (None: torch's default).
        rank, world_size: this process's share of the episodes in a distributed job; with
            ``world_size > 1`` a ``torch.distributed`` process group must be initialised,
            ``batch`` is split over the ranks and gradients are averaged over them weighted by
            frames (see :mod:`locodata.bc.training.distributed`).
        device: where the model trains (``cpu``, ``cuda:N``).
    """

    data: str
    out: str
    steps: int = 1000
    batch: int = 400
    window: int = 100
    tbptt: int = 20
    warmup: int = 50
    lr: float = 1e-3
    lr_schedule: str = "constant"
    lr_final: float = 1e-5
    sampling: str = "episodes"
    burn_in: int | None = None
    oversample_level_changes: float = 1.0
    seed: int = 0
    layout: str = "groq57"
    robot_encoding: bool = False
    delta: float = 0.5
    model: dict[str, Any] = field(default_factory=dict)
    robot: str | None = None
    terrain: str | None = None
    skill: str | None = None
    success: bool | None = None
    val_fraction: float = 0.0
    save_every: int = 50
    log_every: int = 10
    threads: int | None = None
    rank: int = 0
    world_size: int = 1
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("steps", "batch", "window", "tbptt", "save_every", "log_every"):
            if int(getattr(self, name)) <= 0:
                raise LocoDataError(f"train config: {name} must be positive")
        if self.warmup < 0:
            raise LocoDataError("train config: warmup must be >= 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise LocoDataError(f"train config: lr_schedule must be one of"
                                f" {', '.join(LR_SCHEDULES)}, not {self.lr_schedule!r}")
        if self.lr_schedule == "cosine" and not 0.0 <= self.lr_final <= self.lr:
            raise LocoDataError("train config: lr_final must be in [0, lr]")
        if self.sampling not in SAMPLINGS:
            raise LocoDataError(f"train config: sampling must be one of {', '.join(SAMPLINGS)},"
                                f" not {self.sampling!r}")
        if self.sampling == "windows":
            if self.burn_in is None:
                self.burn_in = self.window
            if self.burn_in < 0 or self.burn_in % self.tbptt:
                raise LocoDataError(f"train config: burn_in ({self.burn_in}) must be a"
                                    f" non-negative multiple of tbptt ({self.tbptt})")
            if self.world_size > 1:
                raise LocoDataError("train config: window sampling runs on one process"
                                    " (world_size 1)")
        if not self.oversample_level_changes >= 1.0:
            raise LocoDataError("train config: oversample_level_changes must be >= 1")
        if self.oversample_level_changes > 1.0 and self.sampling != "windows":
            raise LocoDataError("train config: oversample_level_changes needs"
                                " sampling='windows'")
        if not 0.0 <= self.val_fraction < 1.0:
            raise LocoDataError("train config: val_fraction must be in [0, 1)")
        if self.robot_encoding and self.layout == "groq57":
            self.layout = "groq57_robot"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def lr_at(self, epoch: int) -> float:
        """Learning rate of epoch ``epoch`` (0-based) under the schedule."""
        if self.lr_schedule == "constant":
            return float(self.lr)
        frac = min(max(epoch / self.steps, 0.0), 1.0)
        decay = 0.5 * (1.0 + math.cos(math.pi * frac))
        return float(self.lr_final + (self.lr - self.lr_final) * decay)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    @classmethod
    def resumed_from(cls, run: str | os.PathLike, **given: Any) -> TrainConfig:
        """The configuration to continue the run in ``run`` with: the stored run's options
        (:data:`RESUMABLE`) where ``given`` (the options asked for now; ``None`` = not asked)
        names none, ``out`` the run itself. ``Trainer(cfg, resume=True)`` then refuses a
        change that would make the run something else (:data:`FIXED_ON_RESUME`).

        Example:
            >>> cfg = TrainConfig.resumed_from("runs/a", data="pool/", steps=400)  # doctest: +SKIP
        """
        from locodata.bc import checkpoint as ck  # noqa: PLC0415 - the run folder's reader

        stored = ck.read_json(ck.check_run_dir(run) / ck.CONFIG_NAME)["train"]
        base = {k: stored[k] for k in RESUMABLE if k in stored}
        asked = {k: v for k, v in given.items() if v is not None}
        if asked.get("robot_encoding") is False:  # a flag: absent means "as stored"
            asked.pop("robot_encoding")
        return cls(**{"out": str(run), **base, **asked})


@dataclass
class TrainReport:
    """What :func:`train` returns (also written to ``RUN/report.json``)."""

    run: str
    epochs: int
    updates: int
    frames: int
    seconds: float
    frames_per_s: float
    loss_first: float
    loss_last: float
    sigma: list[float]
    action_names: list[str]
    val_action_mse: float | None = None
    val_baseline_mse: float | None = None
    resumed_from: int = 0
    #: observation columns that never vary in the training data (std at the floor): the policy
    #: cannot respond to them, and the deployed step ignores them (see locodata.bc.deploy.step)
    constant_inputs: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
