"""Run folders: claimed atomically by one process, never overwritten, continued in place on resume.

A fresh run claims its folder by creating `config.yaml` exclusively (`O_CREAT | O_EXCL`): of two
processes given the same folder one gets it and the other stops with one line. A resumed run
(`resume=RUN`) continues in RUN itself, with RUN's saved configuration plus the command line's
overrides; it refuses overrides that would change what the saved learner was built for.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from agents.checkpoint import latest_checkpoint, load_settings, resolve_checkpoint

CONFIG = "config.yaml"
#: Settings a resumed run keeps: the saved learner (its env, algorithm and network) was built for them.
FIXED_ON_RESUME = ("env", "agent.name", "agent.net_arch", "agent.activation")
#: Config groups whose choice is a setting saved in the run (`env=landing` chooses `env.name`).
_GROUP_KEYS = {"env": "env.name", "agent": "agent.name"}


def claim(run_dir: Path, config_text: str) -> None:
    """Make `run_dir` this process's run: create it and its `config.yaml`, or fail if it holds anything."""
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(run_dir / CONFIG, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise ValueError(
            f"run folder {str(run_dir)!r} already holds a run; continue it with resume={run_dir} "
            "or choose another hydra.run.dir"
        ) from None
    with os.fdopen(fd, "w") as f:
        f.write(config_text)
    others = sorted(p.name for p in run_dir.iterdir() if p.name != CONFIG)
    if others:
        (run_dir / CONFIG).unlink()
        raise ValueError(f"run folder {str(run_dir)!r} is not empty ({', '.join(others[:3])}); choose another one")


def has_progress(run_dir: Path) -> bool:
    """Whether a run folder holds anything to resume from or to look at (a model or checkpoint)."""
    return latest_checkpoint(run_dir) is not None


def discard(run_dir: Path) -> None:
    """Remove a fresh run's folder that holds nothing to resume (its start failed); keep it otherwise."""
    if run_dir.is_dir() and not has_progress(run_dir):
        shutil.rmtree(run_dir, ignore_errors=True)


def remove_if_empty(path: Path) -> None:
    """Remove a folder Hydra created that no run uses (e.g. the new one of a resumed run), and its parent if empty.

    The parent is `runs/<env>-<agent>` with the default pattern.
    """
    for folder in (path, path.parent):
        try:
            folder.rmdir()
        except OSError:
            return


def resume_point(path: str) -> tuple[Path | None, Path]:
    """(checkpoint to continue from, run folder) of `resume=path`; no checkpoint yet (interrupted early): None."""
    p = Path(path).expanduser()
    if p.is_dir() and latest_checkpoint(p) is None:
        load_settings(p)  # a folder without a run configuration is no run
        return None, p
    return resolve_checkpoint(path)


def resume_settings(run_dir: Path, overrides: list[str], groups: set[str]) -> dict[str, Any]:
    """RUN's saved configuration with the command line's `overrides` applied; changes to FIXED_ON_RESUME refused.

    Args:
        run_dir: the run being resumed.
        overrides: Hydra's task overrides (`key=value`, `env=landing`, `+agent.kwargs.x=1`).
        groups: names of the config groups (`env`, `agent`, `recipe`).

    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    saved = load_settings(run_dir)
    cfg = OmegaConf.create(saved)
    for o in OverridesParser.create().parse_overrides(overrides):
        key = o.key_or_group
        if key == "resume":
            continue
        if o.is_delete():
            raise ValueError(f"resume: deleting {key} is not supported")
        if key in groups:
            kept = OmegaConf.select(cfg, _GROUP_KEYS[key]) if key in _GROUP_KEYS else None
            if kept != o.value():
                raise ValueError(f"resume: {run_dir} keeps its {key} ({kept}); start a new run for {key}={o.value()}")
            continue
        OmegaConf.update(cfg, key, o.value(), merge=True, force_add=o.is_add() or o.is_force_add())
    merged = OmegaConf.to_container(cfg)
    for key in FIXED_ON_RESUME:
        before, after = OmegaConf.select(OmegaConf.create(saved), key), OmegaConf.select(cfg, key)
        if before != after:
            raise ValueError(
                f"resume: {run_dir} was trained with {key}={_show(before)}, this command asks for {_show(after)}; "
                "a resumed run keeps its env, agent and network (start a new run instead)"
            )
    merged["resume"] = str(run_dir)
    return merged


def _show(value: Any) -> str:  # noqa: ANN401
    from omegaconf import OmegaConf

    return str(OmegaConf.to_container(value) if OmegaConf.is_config(value) else value)
