"""Train the JAX-native agents (`agent=ppo_jax`, `agent=apg`) into a run folder laid out like the SB3 one.

The learner's `programs()` give its iteration (jitted: the rollout and the update for PPO, one
differentiable segment plus update for APG) and the rollout its evaluation runs on the device
(`agents.device_eval`, the same episodes as the SB3 path's `agents.evaluate.evaluate_policy`);
Python only loops over iterations to show progress, evaluate on held-out seeds and write checkpoints.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import gymnasium
import jax

import crazyflow_envs  # noqa: F401  (registers the env ids)
from agents import interrupt
from agents.apg import APGConfig, make_apg
from agents.checkpoint import BEST_MODEL, CHECKPOINT_PREFIX, evaluation_score
from agents.config import TrainSettings
from agents.device_eval import Rollout, make_device_evaluator
from agents.jax_policy import load_learner_state, read_policy, save_policy
from agents.plots import plot_learning_curve
from agents.ppo_jax import PPOConfig, make_ppo
from agents.progress import Progress
from agents.runs import resume_point
from agents.tb import RUN_LOG, ScalarWriter

#: Same offset as `agents.callbacks.EVAL_SEED_OFFSET` (not imported: that module pulls in SB3's callbacks).
EVAL_SEED_OFFSET = 1_000_003
#: Config fields filled from the shared agent/env settings rather than from `agent.kwargs`.
_SHARED = {"learning_rate", "net_arch", "activation", "log_std_init", "norm_obs", "norm_reward"}
_CONFIGS = {"ppo_jax": PPOConfig, "apg": APGConfig}


def learner_config(settings: TrainSettings) -> PPOConfig | APGConfig:
    """The algorithm config of `settings.agent`; unknown `agent.kwargs` keys raise ValueError."""
    agent, env = settings.agent, settings.env
    cls = _CONFIGS[agent.name]
    fields = {f.name for f in dataclasses.fields(cls)}
    allowed = sorted(fields - _SHARED)
    unknown = sorted(set(agent.kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"agent.kwargs: unknown key(s) {unknown} for {agent.name}; expected some of {allowed}")
    shared = {"learning_rate": agent.learning_rate, "net_arch": tuple(agent.net_arch), "activation": agent.activation,
              "log_std_init": agent.log_std_init, "norm_obs": env.norm_obs, "norm_reward": env.norm_reward}  # fmt: skip
    return cls(**{k: v for k, v in shared.items() if k in fields}, **dict(agent.kwargs))


def make_learner(settings: TrainSettings) -> tuple[Any, Any]:  # noqa: ANN401
    """(learner, reset training env) for `settings`; the env is seeded with `settings.seed`."""
    learner, env = _build_learner(settings)
    env.reset(seed=settings.seed)
    return learner, env


def _build_learner(settings: TrainSettings) -> tuple[Any, Any]:  # noqa: ANN401
    """(learner, training env) for `settings`, the env not reset yet."""
    if settings.env.name == "swarm":
        raise ValueError("the JAX agents train single-drone envs; env=swarm is not supported")
    if "autoreset_mode" in settings.env.kwargs:
        raise ValueError("autoreset_mode is fixed to 'SameStep' for the JAX agents")
    cfg = learner_config(settings)
    env = gymnasium.make_vec(settings.env.id, num_envs=settings.env.num_envs, autoreset_mode="SameStep",
                             **settings.env.kwargs).unwrapped  # fmt: skip
    keys = tuple(env.single_observation_space.spaces)  # Dict keeps its keys sorted, as flatten_obs expects
    make = make_ppo if settings.agent.name == "ppo_jax" else make_apg
    return make(cfg, env.cfg, keys, env.num_envs), env


class _Run:
    """Evaluation history, checkpoints and the early-stop decision of one training run."""

    def __init__(
        self, settings: TrainSettings, run_dir: Path, learner: Any, obs_dim: int, state: Any,  # noqa: ANN401
        history: list[dict[str, Any]], rollout: Rollout, lowered: threading.Event, t0: float,
    ) -> None:  # fmt: skip
        self.settings, self.run_dir, self.learner, self.rollout = settings, run_dir, learner, rollout
        self.spec = learner.spec(obs_dim)
        self.history = list(history)  # a resumed run continues its evaluation history
        self._wall_offset = history[-1]["wall_s"] if history else 0.0
        self.t0 = t0  # the env built: its reset, the learner's init and the first compile count from here
        self.eval_s = 0.0  # time spent evaluating, waiting for the warm-up included
        self._evaluator: Any = None
        self._warmup_error: Exception | None = None
        # Build the evaluation env (and compile its rollout, unless training compiles that one) and
        # import the plot's matplotlib in the background while the learner compiles: XLA releases the
        # GIL. The thread waits for `lowered` (the learner's first program traced): Python beside
        # the trace would only slow it down.
        self._lowered, self._closing = lowered, False
        self._warmup = threading.Thread(target=self._warm_up_evaluation, args=(state,), daemon=True)
        self._warmup.start()
        self.tb = ScalarWriter(run_dir / "tb" / RUN_LOG)

    def _warm_up_evaluation(self, state: Any) -> None:  # noqa: ANN401
        s = self.settings
        self._lowered.wait()
        if self._closing:  # closed before the first program was lowered (an error, or nothing to train)
            return
        try:
            self._evaluator = make_device_evaluator(
                self.rollout, self.spec.obs_keys, s.env.id, s.eval_episodes, s.seed + EVAL_SEED_OFFSET, s.env.kwargs
            )
            self._evaluator.compile(state)
        except Exception as e:  # re-raised by the first evaluation, where it can be reported
            self._warmup_error = e
        # The learning curve's import (~0.6 s), off the critical path; a missing matplotlib is
        # reported by the plot itself, not as an evaluation error.
        with contextlib.suppress(ImportError):
            import matplotlib.figure  # noqa: F401, PLC0415

    def evaluate(self, state: Any, env_steps: int) -> dict[str, Any]:  # noqa: ANN401
        """Evaluate on the held-out seed (on the env's device), append to evaluations.json."""
        t0 = time.perf_counter()
        self._lowered.set()
        self._warmup.join()
        if self._warmup_error is not None:
            raise self._warmup_error
        result = self._evaluator(state)
        entry = result | {"env_steps": int(env_steps), "wall_s": self._wall_offset + time.perf_counter() - self.t0}
        best = max((evaluation_score(e) for e in self.history), default=None)
        self.history.append(entry)
        (self.run_dir / "evaluations.json").write_text(json.dumps(self.history, indent=1))
        if best is None or evaluation_score(entry) > best:
            self.save(state, self.run_dir / BEST_MODEL, env_steps)
        self.tb.add(env_steps, {f"eval/{k}": entry[k] for k in ("success_rate", "mean_return") if k in entry})
        self.eval_s += time.perf_counter() - t0
        return entry

    def close(self) -> None:
        """Wait for the evaluation warm-up (no thread may be compiling when the process exits); close the log."""
        self._closing = True
        self._lowered.set()
        self._warmup.join()
        self.tb.close()

    def save(self, state: Any, path: Path, env_steps: int) -> None:  # noqa: ANN401
        """Write a checkpoint: the deterministic policy, and the learner state to resume from."""
        save_policy(path, self.spec, *self.learner.actor_params(state), extra={"env_steps": int(env_steps)},
                    learner_state=state)  # fmt: skip


def _loop(
    settings: TrainSettings,
    run: _Run,
    iteration: Any,
    default_sim: Any,
    state: Any,
    steps: int,  # noqa: ANN401
    bar: Progress,
) -> tuple[int, Any, float | None, float]:  # noqa: ANN401
    """Iterate until the budget, the success threshold or an interrupt.

    Returns:
        (env steps, learner state, time to the end of the first iteration [s], time in later ones [s]).

    """
    per_iter, total = run.learner.steps_per_iteration, settings.agent.total_timesteps
    last_eval, last_ckpt, first_iter_s = steps, steps, None
    train_s = 0.0  # time in iterations after the first (which includes compiling)
    while steps < total and interrupt.requested() is None:
        t_iter = time.perf_counter()
        state, metrics = iteration(state, default_sim)
        metrics = jax.device_get(metrics)
        steps += per_iter
        interrupt.progress(unsaved=True)
        if first_iter_s is None:
            first_iter_s = time.perf_counter() - run.t0
        else:
            train_s += time.perf_counter() - t_iter
        postfix = {"reward": f"{metrics['mean_reward']:.3f}", "train_success": f"{metrics['train_success']:.2f}"}
        run.tb.add(
            steps, {"rollout/mean_reward": metrics["mean_reward"], "rollout/train_success": metrics["train_success"]}
        )
        if steps - last_ckpt >= settings.checkpoint_every:
            last_ckpt = steps
            run.save(state, run.run_dir / "checkpoints" / f"{CHECKPOINT_PREFIX}_{steps}_steps.zip", steps)
        if steps - last_eval >= settings.eval_every or steps >= total:
            last_eval = steps
            entry = run.evaluate(state, steps)
            postfix["eval_success"] = f"{entry['success_rate']:.3f}"
            if entry["success_rate"] >= settings.success_threshold:
                bar.update_to(steps, **postfix)
                break
        bar.update_to(steps, **postfix)
    return steps, state, first_iter_s, train_s


def _compile_ahead(iteration: Any, init: Any, key: jax.Array, env: Any) -> Future | None:  # noqa: ANN401
    """Compile the first iteration in a thread, from the shapes of the state that the reset and the init give.

    The reset and the init then compile and run beside the iteration's compile instead of before
    it (on an H200 their compiles took 2.2 s of a 13.4 s first run, BENCHMARKS.md "Fifteenth
    session"). None for an env on several devices, whose state's placement is XLA's to choose:
    its iteration compiles at its first call.
    """
    if len(env.sim.devices) != 1:
        return None
    placed = jax.sharding.SingleDeviceSharding(env.sim.devices[0])
    shapes = init.eval_shape(key, env.state_shape)  # the jitted init: traced once, for this and its call
    state = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=placed, weak_type=x.weak_type), shapes
    )
    pool = ThreadPoolExecutor(1)
    future = pool.submit(iteration.compile, state, env.sim.default_data)
    pool.shutdown(wait=False)
    return future


def train_jax(settings: TrainSettings, run_dir: Path) -> dict[str, Any]:
    """Train `agent=ppo_jax` or `agent=apg`, evaluating and checkpointing; returns the summary (also summary.json)."""
    run_dir = Path(run_dir)
    resume_ckpt, previous = resume_point(settings.resume) if settings.resume else (None, None)  # before any compile
    learner, env = _build_learner(settings)
    t0 = time.perf_counter()
    interrupt.check(0)
    key, lowered = jax.random.key(settings.seed), threading.Event()
    iteration, rollout = learner.programs(on_lowered=lowered.set)
    init = jax.jit(learner.init)
    ahead = _compile_ahead(iteration, init, key, env)
    env.reset(seed=settings.seed)
    state = init(key, env.state)
    steps, history = 0, []
    if resume_ckpt is not None:
        # The whole learner state, envs included: the run continues as if it had never stopped.
        state = load_learner_state(resume_ckpt, like=state)
        steps = int(read_policy(resume_ckpt)[3].get("env_steps", 0))
    interrupt.progress(unsaved=False, steps=steps)
    if previous is not None and (previous / "evaluations.json").exists():
        history = [h for h in json.loads((previous / "evaluations.json").read_text()) if h["env_steps"] <= steps]
    obs_dim = int(sum(s.shape[0] for s in env.single_observation_space.spaces.values()))
    if ahead is not None:
        ahead.result()
    run = _Run(settings, run_dir, learner, obs_dim, state, history, rollout, lowered, t0)
    default_sim = env.sim.default_data
    per_iter, start_steps = learner.steps_per_iteration, steps
    bar = Progress(settings.agent.total_timesteps, steps, settings.agent.name)
    try:
        steps, state, first_iter_s, train_s = _loop(settings, run, iteration, default_sim, state, steps, bar)
    finally:
        bar.close(steps, finished=interrupt.requested() is None)
        run.close()
    # The final state is also the newest checkpoint, so `latest_checkpoint` (which prefers
    # checkpoints/ over model.zip) loads the policy that the summary reports; after an interrupt
    # it is what `resume=` continues from.
    newest = run_dir / "checkpoints" / f"{CHECKPOINT_PREFIX}_{steps}_steps.zip"
    if not newest.exists():
        run.save(state, newest, steps)
    if interrupt.requested() is not None:
        env.close()
        interrupt.check(steps)
    run.save(state, run_dir / "model.zip", steps)
    env.close()
    wall = time.perf_counter() - run.t0
    final = run.history[-1]
    summary = {
        "success_rate": final["success_rate"],
        "mean_return": final["mean_return"],
        "env_steps": int(steps),
        "wall_s": (history[-1]["wall_s"] if history else 0.0) + wall,
        "seed": settings.seed,
        "env": settings.env.id,
        "agent": settings.agent.name,
        "reached_threshold": final["success_rate"] >= settings.success_threshold,
        "resumed_from": str(resume_ckpt) if resume_ckpt else None,
        "first_iteration_s": first_iter_s,  # env setup + tracing + compiling + running the first iteration
        "eval_s": run.eval_s,
        "train_steps_per_s": (steps - start_steps - per_iter) / train_s if train_s > 0 else None,  # after the 1st
        "device": str(jax.devices()[0]),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    plot_learning_curve(run.history, run_dir / "learning_curve.png", f"{settings.env.id} / {settings.agent.name}")
    return summary
