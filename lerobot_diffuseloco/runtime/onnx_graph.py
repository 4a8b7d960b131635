"""The K-step sample as an ONNX graph built node by node, with ONNX Runtime's fused attention.

At batch 1 an ONNX Runtime graph of this model costs mostly per-node overhead (a couple of
microseconds each, for tensors of a few thousand values), so this builder writes
:class:`~.sampler.FastSampler`'s computation with as few nodes as it takes: one ``Gemm``
per linear layer (bias included), ``LayerNormalization``, ``Gelu``, and ONNX Runtime's
``com.microsoft.MultiHeadAttention`` for every attention (the head split, scores, mask,
softmax and merge in one node; the cross-attention keys and values are given per head,
computed once per control step). About 25 nodes per layer and denoising step instead of
the traced graph's 40. The graph runs on ONNX Runtime only (the contrib op); the traced
graph of ``torch.onnx.export`` (standard ops) is the portable one, for TensorRT and others.
Inputs, outputs and metadata are the traced graph's.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper

from lerobot_diffuseloco.runtime.sampler import FastSampler

OPSET = 20  # Gelu


class _Builder:
    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._n = 0

    def const(self, name: str, value) -> str:
        arr = np.asarray(value)
        arr = arr.astype(np.int64) if arr.dtype.kind in "iu" else arr.astype(np.float32)
        self.inits.append(onnx.numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def op(self, op_type: str, inputs: list[str], n_out: int = 1, domain: str = "", **attrs) -> str | list[str]:
        self._n += 1
        outs = [f"{op_type.lower()}_{self._n}_{i}" for i in range(n_out)]
        self.nodes.append(helper.make_node(op_type, inputs, outs, domain=domain or None, **attrs))
        return outs[0] if n_out == 1 else outs


def build_fused_graph(sampler: FastSampler, metadata: str) -> onnx.ModelProto:
    """The ONNX model of ``sampler`` (see the module docstring); ``metadata``: the JSON string
    stored under the ``diffuseloco`` key."""
    s = sampler
    c = s.config
    g = _Builder()
    buf = {k: v.detach().cpu().numpy() for k, v in s.named_buffers() if "." not in k}
    d, heads, dh, n = s.d, s.heads, s.head_dim, s.tokens
    a_dim = c.action_feature.shape[0]
    eps = float(s.ln_eps)
    h = c.n_obs_steps
    n_steps = max(len(s.steps), 1)
    tr = s.encoder

    # Batch-dependent shapes, once.
    batch = g.op("Slice", [g.op("Shape", ["state"]), g.const("i0", [0]), g.const("i1", [1])])
    one = g.const("one_i64", [1])
    tiled_bias = g.op("Tile", [g.const("action_bias", buf["action_bias"]), g.op("Concat", [batch, one], axis=0)])
    kv_shape = g.op("Concat", [batch, g.const("kv_tail", [heads, n_steps, dh])], axis=0)
    shape_tokens = g.const("shape_tokens", [-1, n, d])
    shape_rows = g.const("shape_rows", [-1, d])
    shape_actions = g.const("shape_actions", [-1, a_dim]) if s.steps else None

    def linear(x: str, name: str, w, b) -> str:
        return g.op("Gemm", [x, g.const(f"{name}_w", w), g.const(f"{name}_b", b)])

    def mlp(x: str, name: str, seq) -> str:  # Linear -> Mish -> Linear on (B, h, D) -> (B, h, d)
        l1, l2 = seq[0], seq[2]
        w1 = g.const(f"{name}_w1", l1.weight.detach().numpy().T)
        y = g.op("Add", [g.op("MatMul", [x, w1]), g.const(f"{name}_b1", l1.bias.detach().numpy())])
        y = g.op("Mish", [y])
        w2 = g.const(f"{name}_w2", l2.weight.detach().numpy().T)
        return g.op("Add", [g.op("MatMul", [y, w2]), g.const(f"{name}_b2", l2.bias.detach().numpy())])

    def normalize(x: str, name: str) -> str:  # 2 (x - lo) / span - 1
        lo, span = buf[f"{name}_min"], buf[f"{name}_range"]
        return g.op("Add", [g.op("Mul", [x, g.const(f"{name}_scale", 2.0 / span)]),
                            g.const(f"{name}_shift", -2.0 * lo / span - 1.0)])  # fmt: skip

    # ---- memory: state / goal tokens, then every layer's cross-attention keys and values
    s_n, g_n = normalize("state", "state"), normalize("goal", "goal")
    if tr.separate_goal:
        cond = g.op("Concat", [mlp(s_n, "state_enc", tr.state_encoder), mlp(g_n, "goal_enc", tr.goal_encoder)], axis=1)
    else:
        cond = mlp(g.op("Concat", [s_n, g_n], axis=2), "state_enc", tr.state_encoder)
    pos = tr.memory_pos.detach().numpy()[0, 1:]
    cond = g.op("Add", [cond, g.const("memory_pos", pos)])  # (B, m, d)
    m = pos.shape[0]
    cond_rows = g.op("Reshape", [cond, shape_rows])
    memory = []
    for i in range(s.n_layers):
        kv = linear(cond_rows, f"l{i}_ca_kv", buf[f"l{i}_ca_kv_w"], buf[f"l{i}_ca_kv_b"])  # (B m, 2d)
        kv = g.op(
            "Transpose", [g.op("Reshape", [kv, g.const(f"l{i}_kv_shape", [-1, m, 2 * heads, dh])])], perm=[0, 2, 1, 3]
        )  # fmt: skip  (B, 2H, m, dh)
        k, v = g.op("Split", [kv, g.const(f"l{i}_kv_split", [heads, heads])], n_out=2, axis=1)
        tk = g.op("Expand", [g.const(f"l{i}_time_k", buf[f"l{i}_time_k"].transpose(0, 2, 1)[None]), kv_shape])
        tv = g.op("Expand", [g.const(f"l{i}_time_v", buf[f"l{i}_time_v"][None]), kv_shape])
        memory.append((g.op("Concat", [tk, k], axis=2), g.op("Concat", [tv, v], axis=2)))  # (B, H, K + m, dh)
    self_mask = g.const("self_mask", buf["self_mask"][None, None])
    cross_masks = [g.const(f"cross_mask_{i}", buf["cross_mask"][i][None, None]) for i in range(n_steps)]

    # Decoder weights, registered once and shared by the K unrolled steps.
    keys = ["head_w", "head_b", "final_ln_w", "final_ln_b"] + (["action_in_w"] if s.steps else [])
    for i in range(s.n_layers):
        keys += [f"l{i}_{k}" for k in ("sa_w", "sa_b", "sa_out_w", "sa_out_b", "ca_q_w", "ca_q_b", "ca_out_w",
                                       "ca_out_b", "ff1_w", "ff1_b", "ff2_w", "ff2_b", "ln1_w", "ln1_b", "ln2_w",
                                       "ln2_b", "ln3_w", "ln3_b")]  # fmt: skip
    w = {k: g.const(k, buf[k]) for k in keys}
    shape_qkv = g.const("shape_qkv", [-1, n, 3 * d])
    qkv_split = g.const("qkv_split", [d, d, d])

    def ln(x: str, name: str) -> str:
        return g.op("LayerNormalization", [x, w[f"{name}_w"], w[f"{name}_b"]], axis=-1, epsilon=eps)

    def gemm(x: str, name: str) -> str:
        return g.op("Gemm", [x, w[f"{name}_w"], w[f"{name}_b"]])

    def mha(q: str, k: str, v: str, mask: str) -> str:
        out = g.op("MultiHeadAttention", [q, k, v, "", "", mask], domain="com.microsoft", num_heads=heads, scale=1.0)
        return g.op("Reshape", [out, shape_rows])

    def denoise(sample: str | None, step: int) -> str:
        """The network output (B n, D_a); ``sample`` None: zero actions ("bc")."""
        x = tiled_bias if sample is None else g.op("Gemm", [sample, w["action_in_w"], tiled_bias])
        for i in range(s.n_layers):
            qkv = g.op("Reshape", [gemm(ln(x, f"l{i}_ln1"), f"l{i}_sa"), shape_qkv])
            q, k, v = g.op("Split", [qkv, qkv_split], n_out=3, axis=2)
            x = g.op("Add", [x, gemm(mha(q, k, v, self_mask), f"l{i}_sa_out")])
            q = g.op("Reshape", [gemm(ln(x, f"l{i}_ln2"), f"l{i}_ca_q"), shape_tokens])
            x = g.op("Add", [x, gemm(mha(q, *memory[i], cross_masks[step]), f"l{i}_ca_out")])
            x = g.op("Add", [x, gemm(g.op("Gelu", [gemm(ln(x, f"l{i}_ln3"), f"l{i}_ff1")]), f"l{i}_ff2")])
        return gemm(ln(x, "final_ln"), "head")

    def scalar(value: float) -> str:
        return g.const(f"c{len(g.inits)}", np.float32(value))

    f32 = TensorProto.FLOAT
    inputs = [helper.make_tensor_value_info("state", f32, ["batch", h, c.robot_state_feature.shape[0]]),
              helper.make_tensor_value_info("goal", f32, ["batch", h, c.env_state_feature.shape[0]])]  # fmt: skip
    if not s.steps:  # "bc": one pass from zero actions (their embedding is the bias alone)
        sample = denoise(None, 0)
    else:
        inputs.append(helper.make_tensor_value_info("noise", TensorProto.FLOAT, [s.n_noise, "batch", n, a_dim]))

        def noise(j: int) -> str:
            return g.op(
                "Reshape", [g.op("Gather", ["noise", g.const(f"noise_index_{j}", np.int64(j))], axis=0), shape_actions]
            )

        sample, z = noise(0), 1
        clip = c.clip_sample_range if c.clip_sample else None
        for i, st in enumerate(s.steps):
            out = denoise(sample, i)
            x0 = g.op("Mul", [out, scalar(st["a_out"])])
            if st["a_x"]:
                x0 = g.op("Add", [x0, g.op("Mul", [sample, scalar(st["a_x"])])])
            if clip is not None:
                x0 = g.op("Clip", [x0, scalar(-clip), scalar(clip)])
            new = g.op("Mul", [x0, scalar(st["c_x0"])])
            if st["c_x"]:
                new = g.op("Add", [new, g.op("Mul", [sample, scalar(st["c_x"])])])
            if st["c_out"]:
                new = g.op("Add", [new, g.op("Mul", [out, scalar(st["c_out"])])])
            if st["sigma"] > 0:
                new, z = g.op("Add", [new, g.op("Mul", [noise(z), scalar(st["sigma"])])]), z + 1
            sample = new
    plan = g.op("Slice", [g.op("Reshape", [sample, g.const("shape_plan", [-1, n, a_dim])]),
                          g.const("j0", [s.first]), g.const("jn", [n]), g.const("axis1", [1])])  # fmt: skip
    half = 0.5 * buf["action_range"]
    plan = g.op(
        "Add", [g.op("Mul", [plan, g.const("act_scale", half)]), g.const("act_shift", half + buf["action_min"])]
    )
    g.nodes.append(helper.make_node("Identity", [plan], ["actions"]))
    outputs = [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["batch", n - s.first, a_dim])]
    graph = helper.make_graph(g.nodes, "diffuseloco_fused", inputs, outputs, g.inits)
    opsets = [helper.make_opsetid("", OPSET), helper.make_opsetid("com.microsoft", 1)]
    model = helper.make_model(graph, opset_imports=opsets, producer_name="diffuseloco")
    model.ir_version = 10
    model.metadata_props.add(key="diffuseloco", value=metadata)
    return model
