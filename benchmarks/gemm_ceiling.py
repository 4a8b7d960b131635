"""How fast can this CPU run the sampler at all? The GEMM-only ceiling of each preset.

``diffuseloco bench`` times the whole exported K-step sample. This benchmark asks what the
matrix products alone allow: for a checkpoint of each preset (the shipped default, an
untrained one of the paper's size) it builds an ONNX graph holding only the GEMMs that run
at every denoising step, with the real weight shapes (random values of unit scale), 12
action rows (batch 1), unrolled over the K steps: per decoder layer the self-attention's
input and output projections, the cross-attention's query and output projections (its
keys and values over the memory are computed once per control step, so they are left
out) and the feed-forward's two layers, chained through ``Slice`` where the attention
would be. Attention, layer norms, activations, the embeddings and the scheduler are all
left out, so its frequency is an upper bound on what an fp32 graph of that network
reaches on ONNX Runtime's CPU provider here. Each round times, back to back: the
GEMM-only graph, the full fused graph of ``diffuseloco export`` and a 512 x 512 x 512
fp32 GEMM in numpy on one thread (the machine's dense peak, for reference); the figures
are medians over rounds, all on one thread.

    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/gemm_ceiling.py --json gemm_ceiling.json

Against the issue's targets (paper >= 60 Hz, default >= 300 Hz), it prints the ceiling
and the GFLOP/s a target would need.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # one thread, set before numpy loads
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import onnx  # noqa: E402
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

TARGET_HZ = {"default": 300.0, "paper": 60.0}


def per_step_gemms(model) -> list[tuple[str, int, int]]:
    """(name, out features, in features) of each GEMM a denoising step runs, in order."""
    out = []
    for i, layer in enumerate(model.transformer.decoder.layers):
        d = layer.self_attn.embed_dim
        ff = layer.linear1.out_features
        out += [(f"l{i}_{name}", n_out, n_in) for name, n_out, n_in in (
            ("self_qkv", 3 * d, d), ("self_out", d, d), ("cross_q", d, d), ("cross_out", d, d), ("ff1", ff, d),
            ("ff2", d, ff),
        )]  # fmt: skip
    return out


def gemm_graph(gemms, rows: int, steps: int) -> tuple[onnx.ModelProto, float]:
    """The chained GEMM-only graph of ``steps`` denoising steps, and its GFLOP per run."""
    inits, nodes = [], []
    rng = np.random.default_rng(0)
    for name, n_out, n_in in gemms:
        # Speed does not depend on the values, as long as they stay normal numbers: random
        # weights of the real shapes, scaled so that the activations keep unit size along
        # the chain (the real weights, without the layer norms, would let them fade into
        # denormals or grow to inf over 60 products).
        unit = (rng.standard_normal((n_out, n_in)) / np.sqrt(n_in)).astype(np.float32)
        inits += [numpy_helper.from_array(unit, f"{name}_w"),
                  numpy_helper.from_array(np.zeros(n_out, dtype=np.float32), f"{name}_b")]  # fmt: skip
    d = gemms[0][2]
    inits += [numpy_helper.from_array(np.array(v, dtype=np.int64), n) for n, v in
              (("s0", [0]), ("sd", [d]), ("ax", [1]))]  # fmt: skip
    x, flops = "x", 0.0
    for s in range(steps):
        for name, n_out, n_in in gemms:
            y = f"s{s}_{name}"
            nodes.append(helper.make_node("Gemm", [x, f"{name}_w", f"{name}_b"], [y], transB=1))
            flops += 2.0 * rows * n_out * n_in
            x = y
            if n_out != d and name.endswith("qkv"):  # the attention's place: back to d columns
                nodes.append(helper.make_node("Slice", [x, "s0", "sd", "ax"], [y + "_d"]))
                x = y + "_d"
    graph = helper.make_graph(
        nodes, "gemm_ceiling", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [rows, d])],
        [helper.make_tensor_value_info(x, TensorProto.FLOAT, [rows, d])], inits,
    )  # fmt: skip
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), flops / 1e9


def check_finite(sess, x: np.ndarray) -> None:
    y = sess.run(None, {"x": x})[0]
    if not np.all(np.isfinite(y)) or not 0.01 < float(np.abs(y).mean()) < 100.0:
        raise RuntimeError(f"the GEMM-only graph's output left the normal range (mean |y| {np.abs(y).mean():.3g})")


def _rate(call, seconds: float) -> float:
    """Calls per second of ``call`` over at least ``seconds`` (and 3 calls)."""
    calls, start = 0, time.perf_counter()
    while True:
        call()
        calls += 1
        t = time.perf_counter() - start
        if t >= seconds and calls >= 3:
            return calls / t


def main() -> None:
    import onnxruntime as ort
    import torch

    from lerobot_diffuseloco.runtime.backends import OnnxRuntimeBackend
    from lerobot_diffuseloco.runtime.bench import _cpu_name, resolve_checkpoint
    from lerobot_diffuseloco.runtime.export import example_inputs, export, load_checkpoint

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["default", "paper"], choices=sorted(TARGET_HZ))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.0, help="per backend and round")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.add_session_config_entry("session.set_denormal_as_zero", "1")
    a = np.random.default_rng(0).standard_normal((512, 512), dtype=np.float32)
    report = {"cpu": _cpu_name(), "threads": 1, "rounds": args.rounds, "presets": {}}
    with tempfile.TemporaryDirectory(prefix="gemm-ceiling-") as tmp:
        tmp = Path(tmp)
        runs = {}
        for preset in args.presets:
            loaded = load_checkpoint(resolve_checkpoint(preset, None, tmp)[0])
            config, rows = loaded.config, loaded.config.horizon
            gemms = per_step_gemms(loaded.model)
            model, gflop = gemm_graph(gemms, rows, config.num_inference_steps)
            sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
            x = np.random.default_rng(0).standard_normal((rows, gemms[0][2]), dtype=np.float32)
            check_finite(sess, x)
            export(loaded, tmp / f"{preset}.onnx")
            full = OnnxRuntimeBackend(tmp / f"{preset}.onnx", threads=1)
            state, goal = (t.numpy() for t in example_inputs(loaded, batch=1))
            runs[preset] = {
                "gemm_only": lambda s=sess, x=x: s.run(None, {"x": x}),
                "full_graph": lambda b=full, s=state, g=goal: b.plan(s, g),
            }
            report["presets"][preset] = {
                "gflop_per_sample": gflop, "denoising_steps": config.num_inference_steps, "rows": rows,
                "gemms_per_step": len(gemms), "weights_per_step": sum(o * i for _, o, i in gemms),
                "target_hz": TARGET_HZ[preset],
            }  # fmt: skip
        per_round: dict[str, list[float]] = {"numpy_512_gflops": []}
        for preset, calls in runs.items():
            for c in calls.values():  # warm up
                c()
            per_round |= {f"{preset}/{k}": [] for k in calls}
        for _ in range(args.rounds):
            per_round["numpy_512_gflops"].append(_rate(lambda: a @ a, args.seconds) * 2 * 512**3 / 1e9)
            for preset, calls in runs.items():
                for k, c in calls.items():
                    per_round[f"{preset}/{k}"].append(_rate(c, args.seconds))
    report["numpy_512_gflops"] = statistics.median(per_round["numpy_512_gflops"])
    print(f"{report['cpu']}, 1 thread, median of {args.rounds} rounds")
    print(f"numpy 512x512 fp32 GEMM: {report['numpy_512_gflops']:.1f} GFLOP/s")
    for preset, r in report["presets"].items():
        ceiling = statistics.median(per_round[f"{preset}/gemm_only"])
        hz = statistics.median(per_round[f"{preset}/full_graph"])
        r |= {
            "gemm_only_hz": ceiling, "gemm_only_gflops": ceiling * r["gflop_per_sample"], "full_graph_hz": hz,
            "gemm_share_of_full": hz / ceiling, "target_over_ceiling": r["target_hz"] / ceiling,
            "gflops_needed_for_target": r["target_hz"] * r["gflop_per_sample"],
            "per_round": {k.split("/")[1]: v for k, v in per_round.items() if k.startswith(preset + "/")},
        }  # fmt: skip
        print(
            f"{preset}: {r['weights_per_step']:,} weights x {r['rows']} rows x {r['denoising_steps']} steps = "
            f"{r['gflop_per_sample']:.3f} GFLOP/sample | GEMMs only {ceiling:.1f} Hz "
            f"({r['gemm_only_gflops']:.1f} GFLOP/s) | full graph {hz:.1f} Hz ({100 * hz / ceiling:.0f} % of the "
            f"ceiling) | target {r['target_hz']:.0f} Hz = {r['gflops_needed_for_target']:.1f} GFLOP/s, "
            f"{r['target_over_ceiling']:.2f}x the ceiling"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
