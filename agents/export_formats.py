"""Deployment formats of an extracted deterministic policy: an ONNX graph and a dependency-free C99 file.

Both compute, for one flat float32 observation `obs` (the order the policy was trained on):

    x = clip(obs, obs_low, obs_high)              the env's observation bounds
    x = clip((x - mean) / std, -obs_clip, obs_clip)  the run's normaliser, if it had one
    x = act_i(x @ W_i + b_i)                      for each dense layer i
    action = clip(x, -1, 1)                       when the Python policy clips its mean (PPO)

`std` is sqrt(var + epsilon), folded in float64 and stored as float32. The last layer's
activation is tanh for policies that squash their output (APG, SAC, TD3), none otherwise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Activations the exporters know, as the trainers name them (agents.config.ACTIVATIONS).
ACTIVATIONS = ("tanh", "relu", "elu", "silu")
#: Opset and IR version of the ONNX file: opset 17 runs on onnxruntime >= 1.11 and most embedded runtimes.
ONNX_OPSET, ONNX_IR_VERSION = 17, 8


@dataclasses.dataclass(frozen=True)
class Dense:
    """One fully connected layer y = act(x @ weight + bias).

    Attributes:
        weight: (n_in, n_out) float32.
        bias: (n_out,) float32.
        activation: one of `ACTIVATIONS`, or None for a linear layer.

    """

    weight: np.ndarray
    bias: np.ndarray
    activation: str | None


@dataclasses.dataclass(frozen=True)
class ExportedPolicy:
    """A deterministic MLP policy with its input clipping and normalisation, ready to be written out.

    Attributes:
        layers: the dense layers, input first.
        clip_action: clip the last layer's output to [-1, 1] (what SB3's and ppo_jax's PPO do).
        obs_low: (n_obs,) lower observation bounds of the env (its observation space).
        obs_high: (n_obs,) upper observation bounds.
        obs_mean: (n_obs,) normaliser mean, or None when the run did not normalise observations.
        obs_std: (n_obs,) sqrt(var + epsilon) of the normaliser, or None.
        obs_clip: clip of the normalised observation.
        contract: comment lines describing the observation layout and action meaning.

    """

    layers: tuple[Dense, ...]
    clip_action: bool
    obs_low: np.ndarray
    obs_high: np.ndarray
    obs_mean: np.ndarray | None
    obs_std: np.ndarray | None
    obs_clip: float
    contract: tuple[str, ...]

    def __post_init__(self) -> None:
        n = self.n_obs
        for name in ("obs_low", "obs_high", "obs_mean", "obs_std"):
            value = getattr(self, name)
            assert value is None or value.shape == (n,), (name, None if value is None else value.shape, n)
        for prev, layer in zip(self.layers, self.layers[1:], strict=False):
            assert prev.weight.shape[1] == layer.weight.shape[0], "layer sizes do not chain"
        arrays = [self.obs_low, self.obs_high, self.obs_mean, self.obs_std]
        arrays += [x for layer in self.layers for x in (layer.weight, layer.bias)]
        if not all(np.all(np.isfinite(x)) for x in arrays if x is not None):
            raise ValueError("the policy has non-finite weights or normaliser statistics; it cannot be exported")
        for layer in self.layers:
            if layer.activation is not None and layer.activation not in ACTIVATIONS:
                raise ValueError(f"activation {layer.activation!r} cannot be exported; expected one of {ACTIVATIONS}")

    @property
    def n_obs(self) -> int:
        """Length of the flat observation."""
        return int(self.layers[0].weight.shape[0])

    @property
    def n_act(self) -> int:
        """Length of the action."""
        return int(self.layers[-1].weight.shape[1])


def _f32(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float32)


def to_onnx(policy: ExportedPolicy) -> bytes:
    """The policy as a serialised ONNX model: input `obs` (batch, n_obs), output `action` (batch, n_act)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits: list[onnx.TensorProto] = []
    nodes: list[onnx.NodeProto] = []

    def const(name: str, value: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(_f32(value), name))
        return name

    def node(op: str, inputs: list[str], out: str, **attrs: float) -> str:
        nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    x = node("Max", ["obs", const("obs_low", policy.obs_low)], "obs_above_low")
    x = node("Min", [x, const("obs_high", policy.obs_high)], "obs_in_bounds")
    if policy.obs_mean is not None:
        x = node("Sub", [x, const("obs_mean", policy.obs_mean)], "obs_centred")
        x = node("Div", [x, const("obs_std", policy.obs_std)], "obs_scaled")
        clip = np.float32(policy.obs_clip)
        x = node("Clip", [x, const("obs_clip_low", -clip), const("obs_clip_high", clip)], "obs_normalised")
    for i, layer in enumerate(policy.layers):
        x = node("Gemm", [x, const(f"W{i}", layer.weight), const(f"b{i}", layer.bias)], f"dense{i}")
        if layer.activation == "tanh":
            x = node("Tanh", [x], f"tanh{i}")
        elif layer.activation == "relu":
            x = node("Relu", [x], f"relu{i}")
        elif layer.activation == "elu":
            x = node("Elu", [x], f"elu{i}", alpha=1.0)
        elif layer.activation == "silu":
            x = node("Mul", [x, node("Sigmoid", [x], f"sigmoid{i}")], f"silu{i}")
    if policy.clip_action:
        x = node("Clip", [x, const("action_low", np.float32(-1)), const("action_high", np.float32(1))], "clipped")
    nodes.append(helper.make_node("Identity", [x], ["action"], name="action"))
    graph = helper.make_graph(
        nodes, "crazyflow_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", policy.n_obs])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", policy.n_act])],
        initializer=inits,
    )  # fmt: skip
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)], ir_version=ONNX_IR_VERSION,
        producer_name="crazyflow_envs.agents.export", doc_string="\n".join(policy.contract),
    )  # fmt: skip
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def _c_floats(name: str, values: np.ndarray) -> str:
    """`static const float name[n] = {...};`, every value printed to round-trip exactly (9 digits)."""
    flat = _f32(values).ravel()
    items = [f"{v:.9e}f" for v in flat.tolist()]
    rows = [", ".join(items[i : i + 6]) for i in range(0, len(items), 6)]
    body = ",\n    ".join(rows)
    return f"static const float {name}[{flat.size}] = {{\n    {body}\n}};\n"


_C_ACTIVATIONS = {
    "tanh": "tanhf(v)",
    "relu": "(v > 0.0f ? v : 0.0f)",
    "elu": "(v > 0.0f ? v : expm1f(v))",
    "silu": "(v / (1.0f + expf(-v)))",
}


def to_c(policy: ExportedPolicy) -> str:
    """The policy as one C99 translation unit needing only <math.h>; see the module docstring."""
    n_obs, n_act = policy.n_obs, policy.n_act
    width = max(n_obs, *(layer.weight.shape[1] for layer in policy.layers))
    header = "\n".join((" * " + line).rstrip() for line in policy.contract)
    parts = [
        f"/*\n{header}\n */\n",
        "#include <math.h>\n",
        f"#define CRAZYFLOW_N_OBS {n_obs}\n#define CRAZYFLOW_N_ACT {n_act}\n#define CRAZYFLOW_WIDTH {width}\n",
        _c_floats("OBS_LOW", policy.obs_low),
        _c_floats("OBS_HIGH", policy.obs_high),
    ]
    if policy.obs_mean is not None:
        parts += [_c_floats("OBS_MEAN", policy.obs_mean), _c_floats("OBS_STD", policy.obs_std),
                  f"static const float OBS_CLIP = {policy.obs_clip:.9e}f;\n"]  # fmt: skip
    for i, layer in enumerate(policy.layers):
        # Stored output-major (W^T), so the inner loop of `dense` walks memory contiguously.
        parts += [_c_floats(f"W{i}", layer.weight.T), _c_floats(f"B{i}", layer.bias)]
    parts.append(_C_HELPERS)
    for act, expr in _C_ACTIVATIONS.items():
        if any(layer.activation == act for layer in policy.layers):
            parts.append(f"static float act_{act}(float v) {{ return {expr}; }}\n")
    body = [
        "    float a[CRAZYFLOW_WIDTH], b[CRAZYFLOW_WIDTH];",
        "    int i;",
        "    for (i = 0; i < CRAZYFLOW_N_OBS; ++i) {",
        "        float v = clampf(obs[i], OBS_LOW[i], OBS_HIGH[i]);",
    ]
    if policy.obs_mean is not None:
        body.append("        v = clampf((v - OBS_MEAN[i]) / OBS_STD[i], -OBS_CLIP, OBS_CLIP);")
    body += ["        a[i] = v;", "    }"]
    src, dst = "a", "b"
    for i, layer in enumerate(policy.layers):
        n_in, n_out = layer.weight.shape
        act = f"act_{layer.activation}" if layer.activation else "0"
        body.append(f"    dense(W{i}, B{i}, {n_in}, {n_out}, {src}, {dst}, {act});")
        src, dst = dst, src
    final = "clampf({}[i], -1.0f, 1.0f)" if policy.clip_action else "{}[i]"
    body.append(f"    for (i = 0; i < CRAZYFLOW_N_ACT; ++i) action[i] = {final.format(src)};")
    parts.append(
        "void crazyflow_policy(const float obs[CRAZYFLOW_N_OBS], float action[CRAZYFLOW_N_ACT]) {\n"
        + "\n".join(body) + "\n}\n"
    )  # fmt: skip
    return "\n".join(parts)


_C_HELPERS = """\
static float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* y = act(W x + b) with W stored row by row, one row of n_in weights per output. */
static void dense(const float *w, const float *b, int n_in, int n_out, const float *x, float *y,
                  float (*act)(float)) {
    int o, i;
    for (o = 0; o < n_out; ++o) {
        float s = b[o];
        for (i = 0; i < n_in; ++i) s += w[o * n_in + i] * x[i];
        y[o] = act ? act(s) : s;
    }
}
"""
