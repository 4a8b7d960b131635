"""``diffuseloco bench``: batch-1 inference frequency of the full K-step sample, per backend, in one run.

For a preset, the policy is the shipped default checkpoint (``--preset default``) or an
untrained one of the preset's size (``--preset paper``; speed does not depend on the
weights' values), or ``--checkpoint DIR``. It is exported to ONNX (checked against
PyTorch), then every backend plans from the same history in interleaved rounds (the
machine is shared and noisy: each round times every backend back to back, and the figure
reported is the median over rounds). The JSON has at least
``{"preset", "params", "denoising_steps", "threads", "hz": {BACKEND: float}}``.
"""

from __future__ import annotations

import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from lerobot_diffuseloco.runtime.backends import GRAPH_BACKENDS, cpu_threads, make_backend

BENCH_PRESETS = ("default", "paper")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def resolve_checkpoint(preset: str, checkpoint: str | None, workdir: Path) -> tuple[Path, str]:
    """The checkpoint a bench times, and where it came from."""
    if checkpoint is not None:
        return Path(checkpoint), "given"
    if preset not in BENCH_PRESETS:
        raise ValueError(f"unknown --preset {preset!r}; valid: {', '.join(BENCH_PRESETS)}")
    from lerobot_diffuseloco.runtime.export import make_untrained_checkpoint

    if preset == "default":
        from lerobot_diffuseloco.default_policy import DEFAULT_CHECKPOINT, has_default_checkpoint

        if has_default_checkpoint():
            return DEFAULT_CHECKPOINT, "shipped default"
        return make_untrained_checkpoint(workdir / "default", preset="cpu"), "untrained cpu preset"
    return make_untrained_checkpoint(workdir / "paper", preset="paper"), "untrained paper preset"


def run_bench(preset: str = "default", checkpoint: str | None = None, threads: int | None = None,
              backends: tuple[str, ...] = ("torch_eager", "torch_cached", "onnxruntime"), rounds: int = 5,
              seconds: float = 1.0, tokens: int | None = None, seed: int = 0) -> dict:  # fmt: skip
    """Time each backend (see the module docstring); returns the report."""
    import torch

    from lerobot_diffuseloco.runtime.export import example_inputs, export, load_checkpoint

    threads = cpu_threads() if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"--threads must be at least 1, got {threads}")
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory(prefix="diffuseloco-bench-") as tmp:
        tmp = Path(tmp)
        path, source = resolve_checkpoint(preset, checkpoint, tmp)
        loaded = load_checkpoint(path)
        exported = {}
        for precision, graph in sorted({GRAPH_BACKENDS[b] for b in backends if b in GRAPH_BACKENDS}):
            exported[f"{precision}_{graph}"] = export(loaded, tmp / f"policy_{precision}_{graph}.onnx", tokens=tokens,
                                                      precision=precision, graph=graph)  # fmt: skip
        state, goal = (x.numpy() for x in example_inputs(loaded, batch=1, seed=seed))
        runners = {}
        for name in backends:
            try:
                graph = tmp / f"policy_{'_'.join(GRAPH_BACKENDS[name])}.onnx" if name in GRAPH_BACKENDS else None
                runners[name] = make_backend(name, loaded, graph, seed=seed, threads=threads)
            except RuntimeError as e:  # tensorrt without a GPU: say why, time the others
                print(f"bench: skipping {name}: {e}")
        per_round: dict[str, list[float]] = {name: [] for name in runners}
        latencies: dict[str, list[float]] = {name: [] for name in runners}
        for backend in runners.values():  # warm up (allocations, TensorRT engine build, caches)
            for _ in range(3):
                backend.plan(state, goal)
        for _ in range(rounds):
            for name, backend in runners.items():
                calls, start = 0, time.perf_counter()
                while True:
                    t0 = time.perf_counter()
                    backend.plan(state, goal)
                    t1 = time.perf_counter()
                    latencies[name].append(t1 - t0)
                    calls += 1
                    if t1 - start >= seconds and calls >= 3:
                        break
                per_round[name].append(calls / (t1 - start))
        config = loaded.config
    hz = {name: float(np.median(v)) for name, v in per_round.items()}
    report = {
        "preset": preset if checkpoint is None else config.preset,
        "params": sum(p.numel() for p in loaded.model.parameters()),
        "denoising_steps": 0 if config.objective == "bc" else config.num_inference_steps,
        "threads": threads,
        "hz": hz,
        "checkpoint": source if checkpoint is None else str(path),
        "tokens": next(iter(exported.values()))["tokens"] if exported else config.horizon,
        "batch": 1,
        "rounds": rounds,
        "hz_per_round": per_round,
        "latency_ms": {
            n: {"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3)}
            for n, v in latencies.items()
        },  # fmt: skip
        "speedup_vs_torch_eager": {
            n: float(np.median(np.array(v) / np.array(per_round["torch_eager"]))) for n, v in per_round.items()
        }
        if "torch_eager" in per_round
        else {},  # fmt: skip
        "cpu": _cpu_name(),
    }
    if exported:
        report["export_max_abs_error"] = {p: e["max_abs_error_vs_pytorch"] for p, e in exported.items()}
    return report


def print_report(report: dict) -> None:
    print(f"preset {report['preset']} ({report['checkpoint']}): {report['params']:,} parameters, "
          f"{report['denoising_steps']} denoising steps, batch 1, {report['threads']} threads, "
          f"{report['tokens']} action tokens, {report['cpu']}")  # fmt: skip
    for name, hz in report["hz"].items():
        ratio = report["speedup_vs_torch_eager"].get(name)
        lat = report["latency_ms"][name]
        extra = f"  {ratio:5.2f}x torch_eager" if ratio is not None else ""
        print(f"  {name:13s} {hz:8.1f} Hz   p50 {lat['p50']:7.2f} ms  p99 {lat['p99']:7.2f} ms{extra}")


def write_json(report: dict, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    return out
