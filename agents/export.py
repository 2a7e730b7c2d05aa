"""Export a trained policy for deployment: `python -m agents.export RUN --format onnx|c [--out PATH]`.

RUN is a run folder of `train.py` (its newest model, as `agents.checkpoint.resolve_checkpoint`
picks it) or one checkpoint file. The deterministic policy is extracted with everything between
the env's flat observation and its action: the env's observation bounds, the run's observation
normaliser (VecNormalize for SB3 agents, the running statistics of the JAX agents), the actor MLP
and the final clip (PPO) or tanh (APG, SAC, TD3). The observation layout and the meaning of the
action, read from the run's env, are written into the file as its contract with the firmware
(docs/deploy.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agents.checkpoint import load_normalizer, load_settings, resolve_checkpoint, vecnormalize_path
from agents.config import JAX_AGENTS, SB3_AGENTS
from agents.export_formats import Dense, ExportedPolicy, to_c, to_onnx

FORMATS = {"onnx": (to_onnx, "policy.onnx"), "c": (to_c, "policy.c")}
#: The epsilon of `agents.jax_policy.normalize`: (x - mean) / sqrt(var + 1e-8).
JAX_NORM_EPSILON = 1e-8
#: Frame, unit and meaning of the observation entries of the tasks (their env cards).
OBS_DOCS = {
    "pos": "world frame, m: position",
    "quat": "scalar-last [qx, qy, qz, qw], body-to-world rotation",
    "vel": "world frame, m/s: linear velocity",
    "ang_vel": "body frame, rad/s: angular velocity (gyro)",
    "difference_to_goal": "world frame, m: goal (or landing pad) minus pos",
    "difference_to_target_vel": "world frame, m/s: target velocity minus vel",
    "local_samples": "world frame, m: the next reference points minus pos, [x0, y0, z0, x1, ...]",
}
#: Names and units of the sim command of each control mode (docs/simulator/control.md).
COMMAND_DOCS = {
    "attitude": ("roll [rad]", "pitch [rad]", "yaw [rad]", "collective thrust [N]"),
    "body_rate": ("roll rate wx [rad/s]", "pitch rate wy [rad/s]", "yaw rate wz [rad/s]", "collective thrust [N]"),
    "force_torque": ("collective thrust [N]", "torque x [N m]", "torque y [N m]", "torque z [N m]"),
    "rotor_vel": tuple(f"rotor {i + 1} speed [RPM]" for i in range(4)),
    "state": (*(f"{c} setpoint - current {c} [m]" for c in "xyz"), *(f"v{c} [m/s]" for c in "xyz"),
              *(f"a{c} [m/s^2]" for c in "xyz"), "yaw [rad]", "roll rate [rad/s]", "pitch rate [rad/s]",
              "yaw rate [rad/s]"),
}  # fmt: skip
_TORCH_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "SiLU": "silu"}


def _dense_layers(modules: list[Any]) -> list[Dense]:
    """Dense layers of a sequence of torch modules (Linear followed by optional activations)."""
    layers: list[Dense] = []
    for m in modules:
        kind = type(m).__name__
        if kind == "Linear":
            w = m.weight.detach().cpu().numpy().T
            layers.append(Dense(w.astype(np.float32), m.bias.detach().cpu().numpy().astype(np.float32), None))
            continue
        name = _TORCH_ACTIVATIONS.get(kind) or ("elu" if kind == "ELU" and m.alpha == 1.0 else None)
        if name is None or not layers or layers[-1].activation is not None:
            raise ValueError(f"the policy network has a {kind} module where the exporter expects Linear layers "
                             f"each followed by one of {sorted(_TORCH_ACTIVATIONS.values()) + ['elu']}")  # fmt: skip
        layers[-1] = Dense(layers[-1].weight, layers[-1].bias, name)
    return layers


def _with_output(layers: list[Dense], squash: bool) -> list[Dense]:
    """Layers with a tanh on the last one when the policy squashes its mean."""
    last = layers[-1]
    if squash and last.activation is None:
        layers = [*layers[:-1], Dense(last.weight, last.bias, "tanh")]
    return layers


def sb3_actor(model: Any) -> tuple[list[Dense], bool]:  # noqa: ANN401
    """(dense layers, clip_action) of an SB3 PPO, SAC or TD3 model's deterministic actor."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    policy = model.policy
    low, high = policy.action_space.low, policy.action_space.high
    if not (np.all(low == -1.0) and np.all(high == 1.0)):
        raise ValueError(f"only actions in [-1, 1] can be exported, the model's action space is {policy.action_space}")
    if isinstance(policy, ActorCriticPolicy):  # PPO: mean of the Gaussian, clipped by `predict`
        extractor = policy.features_extractor if policy.share_features_extractor else policy.pi_features_extractor
        modules, squash = [*policy.mlp_extractor.policy_net, policy.action_net], bool(policy.squash_output)
    elif hasattr(policy, "actor") and hasattr(policy.actor, "latent_pi"):  # SAC: tanh of the mean
        extractor, modules, squash = policy.actor.features_extractor, [*policy.actor.latent_pi, policy.actor.mu], True
    elif hasattr(policy, "actor") and hasattr(policy.actor, "mu"):  # TD3: the actor ends in its own Tanh
        extractor, modules, squash = policy.actor.features_extractor, list(policy.actor.mu), True
    else:
        raise ValueError(f"{type(model).__name__} policies cannot be exported; expected PPO, SAC or TD3")
    if not isinstance(extractor, FlattenExtractor):
        raise ValueError(f"the policy's features extractor {type(extractor).__name__} cannot be exported")
    layers = _dense_layers(modules)
    return _with_output(layers, squash), not squash


def jax_actor(spec: Any, actor_params: Any) -> tuple[list[Dense], bool]:  # noqa: ANN401
    """(dense layers, clip_action) of a JAX agent's actor (`agents.jax_policy.MLP` parameters)."""
    params = actor_params["params"]
    names = sorted(params, key=lambda k: int(k.rsplit("_", 1)[1]))  # Dense_0, Dense_1, ...
    layers = [Dense(np.asarray(params[k]["kernel"], np.float32), np.asarray(params[k]["bias"], np.float32),
                    spec.activation if i < len(names) - 1 else None) for i, k in enumerate(names)]  # fmt: skip
    return _with_output(layers, spec.squash), not spec.squash


def _make_env(settings: dict[str, Any]) -> Any:  # noqa: ANN401
    """The run's env (one world), for its observation space, rate and action mapping."""
    import gymnasium

    import crazyflow_envs  # noqa: F401  (registers the env ids)

    env_cfg = settings["env"]
    if env_cfg.get("name") == "swarm":
        raise ValueError("swarm runs cannot be exported yet: the exporter handles single-drone envs")
    # Where the run trained does not change the observation or the action map: build it on the CPU.
    kwargs = {k: v for k, v in (env_cfg.get("kwargs") or {}).items() if k not in ("device", "devices", "step_kernel")}
    try:
        return gymnasium.make_vec(env_cfg["id"], num_envs=1, **kwargs).unwrapped
    except Exception as e:  # an unknown id or a bad keyword: the run's config.yaml does not fit this code
        raise ValueError(f"the run's env {env_cfg.get('id')!r} could not be built ({type(e).__name__}: {e})") from None


def obs_layout(env: Any, keys: tuple[str, ...]) -> list[tuple[str, int, int]]:  # noqa: ANN401
    """(key, start, size) of each observation entry in the flat order `keys`."""
    spaces = env.single_observation_space.spaces
    unknown = sorted(set(keys) - set(spaces))
    if unknown:
        raise ValueError(f"the policy observes {unknown}, which the run's env does not have ({sorted(spaces)})")
    fields, start = [], 0
    for k in keys:
        size = int(np.prod(spaces[k].shape))
        fields.append((k, start, size))
        start += size
    return fields


def action_mapping(env: Any) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN401
    """(offset (k,), slope (k, 4)) of the env's action -> command map, command = offset + slope @ action.

    Read off `crazyflow_envs.actions.action_to_command` at the zero action and the unit actions,
    with the drone at the origin (state control offsets the setpoint from the current position).
    """
    import jax.numpy as jnp

    from crazyflow_envs.actions import ACTION_SIZE, action_to_command

    data = env.sim.default_data
    data = data.replace(states=data.states.replace(pos=jnp.zeros_like(data.states.pos)))
    cfg = env.cfg

    def command(a: np.ndarray) -> np.ndarray:
        action = jnp.asarray(a, jnp.float32).reshape(1, 1, ACTION_SIZE)
        return np.asarray(action_to_command(action, data, cfg.control, cfg.dynamics, cfg.action_scale))[0, 0]

    offset = command(np.zeros(ACTION_SIZE)).astype(np.float64)
    slope = np.stack([command(e) - offset for e in np.eye(ACTION_SIZE)], axis=-1)
    return offset, slope


def _contract(
    source: str, settings: dict[str, Any], env: Any, fields: list[tuple[str, int, int]], normaliser: str,  # noqa: ANN401
) -> tuple[str, ...]:  # fmt: skip
    """The comment block documenting what goes in and what comes out (see docs/deploy.md)."""
    control = env.cfg.control.value
    n_obs = sum(size for _, _, size in fields)
    lines = [
        "crazyflow_envs policy, exported by `python -m agents.export`.",
        f"Source: {source} (agent {settings['agent']['name']}, env {settings['env']['id']},"
        f" env kwargs {json.dumps(settings['env'].get('kwargs') or {})}).",
        "",
        "C: void crazyflow_policy(const float obs[CRAZYFLOW_N_OBS], float action[CRAZYFLOW_N_ACT]);",
        "ONNX: input `obs` float32 (batch, n_obs), output `action` float32 (batch, 4).",
        f"Call it once per control period: {env.freq} Hz ({1000 / env.freq:g} ms); hold the command in between.",
        "",
        f"Observation: {n_obs} floats, in this order (the env's Dict keys, sorted, each flattened):",
    ]
    width = max(len(k) for k, _, _ in fields)
    for k, start, size in fields:
        where = f"obs[{start}:{start + size}]"
        lines.append(f"  {where.ljust(14)}{k.ljust(width)}  {OBS_DOCS.get(k, 'see the env card')}")
    lines += [
        "  World frame: z up, gravity along -z [m/s^2], positions relative to the arena origin used in training.",
        "  Inputs are clipped to the env's observation bounds, then normalised inside the policy:",
        f"  {normaliser}.",
        "",
        f"Action: 4 floats in [-1, 1]. The env turns them into the sim's `{control}` command",
        f"(dynamics {env.cfg.dynamics.value}, drone {env.sim.drone}):",
    ]
    offset, slope = action_mapping(env)
    names = COMMAND_DOCS.get(control, tuple(f"command[{j}]" for j in range(len(offset))))
    for j, name in enumerate(names):
        terms = [(slope[j, i], f" * action[{i}]") for i in range(slope.shape[1]) if slope[j, i] != 0]
        if offset[j] != 0 or not terms:
            terms.insert(0, (offset[j], ""))
        value = "".join(f"{' - ' if c < 0 else ' + '}{abs(c):.6g}{t}" for c, t in terms)
        lines.append(f"  {name} = {value[3:] if value.startswith(' + ') else '-' + value[3:]}")
    lines += [
        f"  The sim consumes the `{control}` command at {env.sim.control_freq} Hz and steps at {env.sim.freq} Hz;",
        "  the firmware sends it as the matching setpoint (docs/deploy.md explains the units).",
    ]
    return tuple(lines)


Normaliser = tuple[np.ndarray, np.ndarray, float, str]  # (mean, std = sqrt(var + eps), clip, description)


def _describe(eps: float, clip: float, source: str) -> str:
    return f"x = clip((x - mean) / sqrt(var + {eps:g}), -{clip:g}, {clip:g}) ({source})"


def _jax_parts(ckpt: Path) -> tuple[list[Dense], bool, tuple[str, ...], Normaliser | None]:
    """(layers, clip_action, observation keys, normaliser) of a JAX-agent checkpoint."""
    from agents.jax_policy import read_policy

    spec, actor, stats, _ = read_policy(ckpt)
    layers, clip_action = jax_actor(spec, actor)
    norm = None
    if spec.norm_obs:  # float32 throughout, as the agent computes it
        std = np.sqrt(np.asarray(stats.var, np.float32) + np.float32(JAX_NORM_EPSILON))
        clip = float(spec.clip_obs)
        norm = np.asarray(stats.mean, np.float32), std, clip, _describe(JAX_NORM_EPSILON, clip, "running statistics")
    return layers, clip_action, tuple(spec.obs_keys), norm


def _sb3_parts(agent: str, ckpt: Path, env: Any) -> tuple[list[Dense], bool, tuple[str, ...], Normaliser | None]:  # noqa: ANN401
    """(layers, clip_action, observation keys, normaliser) of an SB3 checkpoint and its VecNormalize."""
    from agents.factory import load_algorithm

    layers, clip_action = sb3_actor(load_algorithm(agent, str(ckpt)))
    keys = tuple(env.single_observation_space.spaces)  # agents.vec_env.SB3VecEnv's order
    vecnorm = load_normalizer(vecnormalize_path(ckpt))
    norm = None
    if vecnorm is not None and vecnorm.norm_obs:
        eps, clip = float(vecnorm.epsilon), float(vecnorm.clip_obs)
        std = np.sqrt(np.asarray(vecnorm.obs_rms.var, np.float64) + eps)
        norm = np.asarray(vecnorm.obs_rms.mean), std, clip, _describe(eps, clip, "VecNormalize statistics")
    return layers, clip_action, keys, norm


def extract_policy(run: str) -> ExportedPolicy:
    """The deterministic policy of a run folder or checkpoint file, ready for `to_onnx` / `to_c`."""
    ckpt, run_dir = resolve_checkpoint(run)
    settings = load_settings(run_dir)
    try:
        agent = settings["agent"]["name"]
        settings["env"]["id"]
    except (KeyError, TypeError):
        raise ValueError(f"{run_dir / 'config.yaml'} has no agent.name or env.id") from None
    if agent not in SB3_AGENTS + JAX_AGENTS:
        raise ValueError(f"agent {agent!r} of {run_dir} is unknown; expected one of {SB3_AGENTS + JAX_AGENTS}")
    env = _make_env(settings)
    try:
        if agent in JAX_AGENTS:
            layers, clip_action, keys, norm = _jax_parts(ckpt)
        else:
            layers, clip_action, keys, norm = _sb3_parts(agent, ckpt, env)
        fields = obs_layout(env, keys)
        n_obs = sum(size for _, _, size in fields)
        if n_obs != layers[0].weight.shape[0]:
            raise ValueError(f"the policy takes {layers[0].weight.shape[0]} inputs but the env's observation "
                             f"{list(keys)} has {n_obs}")  # fmt: skip
        spaces = env.single_observation_space.spaces
        mean, std, clip, described = norm or (None, None, 0.0, "none (the run did not normalise observations)")
        return ExportedPolicy(
            layers=tuple(layers), clip_action=clip_action,
            obs_low=np.concatenate([np.ravel(spaces[k].low) for k in keys]).astype(np.float32),
            obs_high=np.concatenate([np.ravel(spaces[k].high) for k in keys]).astype(np.float32),
            obs_mean=None if mean is None else np.asarray(mean, np.float32),
            obs_std=None if std is None else np.asarray(std, np.float32), obs_clip=clip,
            contract=_contract(str(ckpt), settings, env, fields, described),
        )  # fmt: skip
    finally:
        env.close()


def export(run: str, fmt: str, out: str | Path | None = None) -> Path:
    """Write the policy of `run` in format `fmt` ("onnx" or "c") to `out` (default RUN/policy.onnx|c)."""
    if fmt not in FORMATS:
        raise ValueError(f"format={fmt!r} is unknown; expected one of {sorted(FORMATS)}")
    writer, default_name = FORMATS[fmt]
    policy = extract_policy(run)
    path = Path(out) if out is not None else resolve_checkpoint(run)[1] / default_name
    content = writer(policy)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one line on stderr and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Print `error: message` and exit 2."""
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit status."""
    parser = _Parser(prog="python -m agents.export", description=__doc__.splitlines()[0])
    parser.add_argument("run", help="run folder of train.py, or one checkpoint file")
    parser.add_argument("--format", required=True, choices=sorted(FORMATS), help="output format")
    parser.add_argument("--out", default=None, help="output file (default: RUN/policy.onnx or RUN/policy.c)")
    args = parser.parse_args(argv)
    try:
        path = export(args.run, args.format, args.out)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
