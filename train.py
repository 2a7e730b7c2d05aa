"""Train a policy: `python train.py` (PPO on DroneReachPos-v0), `python train.py env=landing agent=sac`.

Hydra composes configs/train.yaml; every run claims its own folder under runs/ (see agents/runs.py)
and writes the model, config.yaml, TensorBoard logs, learning_curve.png, summary.json and an
evaluation recording into it. Ctrl-C or SIGTERM stops at the next safe point with a checkpoint
and one line saying how to resume; `resume=RUN` continues RUN in place.
"""

from __future__ import annotations

import atexit
import logging
import os
import secrets
import sys
from pathlib import Path

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from agents import interrupt, runs
from agents.config import JAX_AGENTS, TrainSettings, register_configs
from agents.jax_cache import configure_compilation_cache, configure_gpu_autotune, configure_gpu_memory

register_configs()
# The run folder's suffix: one per process, drawn once (6 hex digits; `runs.claim` catches the rare clash).
_RUN_SUFFIX = secrets.token_hex(3)
OmegaConf.register_new_resolver("run_suffix", lambda: _RUN_SUFFIX, replace=True)


def _settings(cfg: DictConfig) -> TrainSettings:
    """The typed settings: the composed config, or for `resume=RUN` RUN's saved one plus the overrides."""
    if cfg.resume is None:
        return OmegaConf.to_object(cfg)  # runs the dataclasses' validation
    hc = HydraConfig.get()
    _, run_dir = runs.resume_point(cfg.resume)
    merged = runs.resume_settings(run_dir, list(hc.overrides.task), {k for k in hc.runtime.choices if "/" not in k})
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainSettings), merged))
    except OmegaConfBaseException as e:
        raise ValueError(f"resume: {one_line(e)}") from None


def _train(settings: TrainSettings, run_dir: Path) -> dict:
    interrupt.check(0)
    if settings.agent.name in JAX_AGENTS:
        from agents.jax_training import train_jax as train
    else:
        from agents.training import train_sb3 as train
    # Hydra logs at INFO; JAX's backend probing ("Unable to initialize backend 'tpu'") is no news to
    # a user. Set after JAX's import: a level set before it also becomes XLA's C++ log level,
    # overriding TF_CPP_MIN_LOG_LEVEL (`agents.jax_cache.configure_compilation_cache`).
    logging.getLogger("jax").setLevel(logging.WARNING)
    interrupt.check(0)  # the imports take seconds
    return train(settings, run_dir)


def run(cfg: DictConfig) -> dict:
    """Validate the config, claim (or, resuming, reuse) the run folder and train; returns the run summary."""
    hydra_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        settings = _settings(cfg)
    except BaseException:
        runs.remove_if_empty(hydra_dir)  # Hydra made it before the config could be checked
        raise
    resuming = settings.resume is not None
    run_dir = runs.resume_point(settings.resume)[1] if resuming else hydra_dir
    config_text = yaml.safe_dump(OmegaConf.to_container(OmegaConf.structured(settings)), sort_keys=False)
    if resuming:
        if run_dir.resolve() != hydra_dir.resolve():
            runs.remove_if_empty(hydra_dir)
        (run_dir / runs.CONFIG).write_text(config_text)  # the budget and schedule of the continued run
    else:
        runs.claim(run_dir, config_text)
    interrupt.set_run(run_dir)
    try:
        summary = _train(settings, run_dir)
        interrupt.check(summary["env_steps"])  # came after training: the run is saved, skip the recording
        if settings.record:
            from agents.recording import record_evaluation

            record_evaluation(settings, run_dir)
    except interrupt.Interrupted as e:
        interrupt.report(e.steps)
        sys.exit(e.exit_code)
    except BaseException:
        if not resuming:
            runs.discard(run_dir)  # a run that failed before its first checkpoint leaves no folder
        raise
    print(f"run folder: {run_dir}\n" + yaml.safe_dump(summary, sort_keys=False), end="")
    return summary


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> float:
    """Hydra entry point; returns the objective (`objective`, a summary key) for sweepers such as optuna."""
    try:
        return float(run(cfg)[cfg.objective])
    except ValueError as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        sys.exit(2)
    except TypeError as e:
        if "unexpected keyword argument" not in str(e):  # a bug, not a config error: keep the traceback
            raise
        print(f"error: env.kwargs: {one_line(e)}", file=sys.stderr)  # the envs' own TypeError, as Python's
        sys.exit(2)


def _exit_without_teardown() -> None:
    """At exit after a finished run, the last handler: skip the interpreter's teardown of the modules.

    Everything is written by then (the run's files are closed, rerun flushed, threads joined, every
    other exit handler ran), and tearing down torch, SB3 and JAX took ~2 s of the default run's
    ~30 s on the 2-core CPU (BENCHMARKS.md, "Tenth session"). Any other exit keeps the teardown.
    """
    if _finished:
        logging.shutdown()  # the one handler registered before this one (at `import logging`)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


_finished = False


def one_line(e: BaseException) -> str:
    """An exception (and, for Hydra's, its cause) as one line."""
    parts: list[str] = []
    while e is not None and len(parts) < 3:
        lines = str(e).split("\n")
        text = " ".join(lines[0].split()).rstrip(".")
        options = [ln.strip() for ln in lines if ln.startswith("\t") and "=" not in ln]  # Hydra's "Available options"
        if options:
            text += f" (available: {', '.join(options)})"
        if getattr(e, "override", None):  # Hydra's OverrideParseException
            text = f"cannot parse {e.override!r}: {text}"
        if text and text not in parts:
            parts.append(text)
        e = e.__cause__
    return ": ".join(parts)


if __name__ == "__main__":
    # Only for the command line (tests import this module): JAX, PyTorch and SB3 are imported
    # later, in `_train`, so a Ctrl-C while they load is already handled.
    interrupt.install()
    configure_compilation_cache()  # before JAX is imported
    configure_gpu_autotune()
    configure_gpu_memory()
    atexit.register(_exit_without_teardown)  # before JAX, torch and rerun register theirs: runs after them
    full_errors = bool(os.environ.get("HYDRA_FULL_ERROR"))
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises its errors (below: one line) instead of printing them
    try:
        main()
    except (HydraException, OmegaConfBaseException) as e:  # unknown keys or groups, bad types, bad syntax
        if full_errors:
            raise
        print(f"error: {one_line(e)}", file=sys.stderr)
        sys.exit(2)
    _finished = True
