"""Where a run's metrics go besides ``metrics.csv``: TensorBoard and Weights & Biases.

``metrics.csv`` is always written and stays the source of truth (a resume rewrites it from the
checkpoint). ``train.loggers`` (``--logger csv,tensorboard,wandb``) names further sinks. They
all sit behind one stable-baselines3 ``Logger``, the agent's own, so each mirrors

* every metrics row, as ``sprl/<column>`` (the metrics.csv column names), and
* SB3's diagnostics: ``train/*`` (losses, entropy, learning rate, ...), ``rollout/*``
  (episode return and length from ``info["episode"]``, success rate) and ``time/*``,

all keyed by env steps. Files::

    RUN/tensorboard/events.out.tfevents.*   one folder per run; a resume adds a file whose
                                            purge_step hides what the killed process wrote
                                            after the last finished iteration
    RUN/wandb/                              W&B's own run folder (offline runs: ``wandb sync``)
    RUN/wandb/sprl_run_id                   the W&B run id, so a resume continues that W&B run

W&B reads its usual environment (``WANDB_MODE=offline``, ``WANDB_PROJECT``, ``WANDB_ENTITY``,
``WANDB_API_KEY``); the W&B run's config is the run's resolved config. W&B ignores points
logged at a step below the last one it holds, so after a kill it may keep the killed process's
copy of the iteration that was redone, where TensorBoard keeps the new one.
"""

from __future__ import annotations

import importlib.util
import numbers
import os
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from sprlcli.errors import ConfigError

LOGGERS = ("csv", "tensorboard", "wandb")
# logger -> (module that must import, extra that installs it)
REQUIREMENTS = {"tensorboard": ("tensorboard", "tensorboard"), "wandb": ("wandb", "wandb")}
ROW_PREFIX = "sprl/"
TB_FOLDER = "tensorboard"
WANDB_FOLDER = "wandb"
WANDB_ID_FILE = "sprl_run_id"


def normalize(names: Any) -> list[str]:
    """The logger list a config stores: ``csv`` first (it is always written), no repeats.

    Accepts a list or a comma-separated string; raises ``ValueError`` naming what is allowed.
    """
    if isinstance(names, str):
        names = [n for n in (p.strip() for p in names.split(",")) if n]
    if not isinstance(names, (list, tuple)):
        raise ValueError(f"expected a list of loggers ({', '.join(LOGGERS)})")
    bad = [n for n in names if n not in LOGGERS]
    if bad:
        raise ValueError(f"unknown logger {bad[0]!r}; allowed: {', '.join(LOGGERS)}")
    return ["csv", *dict.fromkeys(n for n in names if n != "csv")]


def check_available(names: Iterable[str], where: str) -> None:
    """A ConfigError naming the extra to install when a chosen logger's package is missing.

    Only looks the module up (nothing is imported), so it is cheap enough to run while a
    config resolves, before anything is written.
    """
    for name in names:
        if name not in REQUIREMENTS:
            continue
        module, extra = REQUIREMENTS[name]
        if importlib.util.find_spec(module) is None:
            raise ConfigError(
                f"train.loggers includes {name} (in {where}), but the {module} package is not "
                f"installed. Install it with `pip install 'sprl[{extra}]'` (or `pip install "
                f"{module}`), or leave {name} out of --logger."
            )


def row_values(row: dict[str, Any]) -> dict[str, float]:
    """A metrics row as logger scalars: ``sprl/<column>`` -> float; NaN kept, the rest dropped."""
    return {ROW_PREFIX + k: float(v) for k, v in row.items() if _is_number(v)}


def _is_number(value: Any) -> bool:
    # numbers.Real covers Python and numpy scalars (and bools); arrays and strings are left out.
    return isinstance(value, numbers.Real)


class RunLogger:
    """The SB3 ``Logger`` of a run's extra sinks; ``sb3`` is handed to the agent."""

    def __init__(self, sb3_logger: Any) -> None:
        self.sb3 = sb3_logger

    @classmethod
    def open(
        cls, names: Iterable[str], run_path: Path, config: dict[str, Any], start_step: int
    ) -> RunLogger | None:
        """The logger of ``names`` (None when only csv), continuing after ``start_step``.

        ``start_step`` is the env-step count of the last finished iteration (0 for a new run).
        """
        from stable_baselines3.common.logger import configure

        names = [n for n in names if n != "csv"]
        if not names:
            return None
        run_path = Path(run_path)
        logger = configure(str(run_path), format_strings=[])  # no stdout / csv of SB3's own
        for name in names:
            if name == "tensorboard":
                logger.output_formats.append(_tensorboard(run_path / TB_FOLDER, start_step))
            elif name == "wandb":
                logger.output_formats.append(_wandb(run_path, config))
        return cls(logger)

    def write_row(self, row: dict[str, Any]) -> None:
        """Record a finished iteration's row and flush everything pending at its env steps.

        SB3's ``train/*`` values of this iteration's update are pending until now, so they
        land at the same step as the row.
        """
        for key, value in row_values(row).items():
            self.sb3.record(key, value)
        self.sb3.dump(step=int(row["env_steps"]))

    def close(self) -> None:
        self.sb3.close()


def _tensorboard(folder: Path, start_step: int) -> Any:
    """SB3's TensorBoard writer, with a purge step when continuing a run.

    A resumed run restarts the iteration after ``start_step``; the points the killed process
    logged beyond it would otherwise be shown twice. TensorBoard hides events of earlier files
    at steps >= ``purge_step`` once a file starting with it is read.
    """
    from stable_baselines3.common.logger import TensorBoardOutputFormat
    from torch.utils.tensorboard import SummaryWriter

    class _ResumableTensorBoard(TensorBoardOutputFormat):
        # SB3's __init__ takes no purge step; the writer is the only state it sets up.
        def __init__(self, log_dir: str, purge_step: int | None) -> None:
            self.writer = SummaryWriter(log_dir=log_dir, purge_step=purge_step)
            self._is_closed = False

    folder.mkdir(parents=True, exist_ok=True)
    return _ResumableTensorBoard(str(folder), start_step + 1 if start_step > 0 else None)


def _wandb(run_path: Path, config: dict[str, Any]) -> Any:
    """An SB3 output format that logs to one W&B run per run directory."""
    import wandb
    from stable_baselines3.common.logger import KVWriter

    from sprlcli.atomic import atomic_write

    folder = run_path / WANDB_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    id_file = folder / WANDB_ID_FILE
    run_id = id_file.read_text().strip() if id_file.exists() else uuid.uuid4().hex[:12]
    if not id_file.exists():
        atomic_write(id_file, run_id)
    try:
        run = wandb.init(
            dir=str(run_path),  # W&B makes RUN/wandb/ inside it
            id=run_id,
            resume="allow",
            name=run_path.resolve().name,
            project=os.environ.get("WANDB_PROJECT") or "sprl",
            config=config,
            # sprl's own lines already go to the terminal / log.txt; W&B capturing the console
            # would replace file descriptors 1 and 2, which `--json` and the launcher redirect.
            settings=wandb.Settings(console="off"),
        )
    except Exception as exc:  # not logged in, no network, a bad WANDB_* setting
        raise ConfigError(
            f"W&B could not start a run for {run_path} ({type(exc).__name__}: {exc}). Log in "
            "with `wandb login` or set WANDB_API_KEY, or log offline with WANDB_MODE=offline "
            "(then `wandb sync`). Nothing was trained (a new run's folder is removed again): "
            "once W&B works, run the same command again."
        ) from None

    class _WandbOutputFormat(KVWriter):
        def write(self, key_values: dict, key_excluded: dict, step: int = 0) -> None:
            data = {
                k: float(v)
                for k, v in key_values.items()
                if _is_number(v) and "wandb" not in (key_excluded.get(k) or ())
            }
            if data:
                run.log(data, step=step)

        def close(self) -> None:
            run.finish()

    return _WandbOutputFormat()
