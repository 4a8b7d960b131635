"""The shipped default DiffuseLoco policy for the Go1 (``--policy default``).

A ``pretrained_model`` folder inside the package: the CPU preset trained by ``lerobot-train``
on a dataset collected by ``diffuseloco collect`` (the commands are in docs/policy.md),
with only its EMA weights kept (:func:`slim_checkpoint`), so it is a few MB.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

DEFAULT_CHECKPOINT = Path(__file__).parent / "checkpoints" / "go1_default"


def has_default_checkpoint() -> bool:
    return (DEFAULT_CHECKPOINT / "config.json").is_file() and (DEFAULT_CHECKPOINT / "model.safetensors").is_file()


def slim_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy a lerobot-train ``pretrained_model`` folder keeping only the weights that act.

    The EMA weights become the model's (``use_ema`` false in the copy's config), the
    training-only EMA copy and step count are dropped: the copy acts exactly as the
    original and is half its size. The processors' files are copied unchanged.
    """
    import torch
    from safetensors.torch import load_file, save_file

    src, dst = Path(src), Path(dst)
    config = json.loads((src / "config.json").read_text())
    if config.get("type") != "diffuseloco":
        raise ValueError(f"{str(src)!r} is not a DiffuseLoco checkpoint folder")
    tensors = load_file(src / "model.safetensors")
    prefix = "ema_model." if config.get("use_ema", True) and any(k.startswith("ema_model.") for k in tensors) \
        else "model."  # fmt: skip
    kept = {"model." + k[len(prefix) :]: v.contiguous() for k, v in tensors.items() if k.startswith(prefix)}
    if not kept:
        raise ValueError(f"no {prefix}* weights in {str(src / 'model.safetensors')!r}")
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.is_file() and f.name not in ("model.safetensors", "config.json", "train_config.json"):
            shutil.copy2(f, dst / f.name)
    config["use_ema"] = False
    (dst / "config.json").write_text(json.dumps(config, indent=4) + "\n")
    save_file({k: v.to(torch.float32) for k, v in kept.items()}, dst / "model.safetensors")
    return dst
