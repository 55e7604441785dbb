"""One self-contained steered-policy directory per task: base policy, processors, world model, verifiers, plan.

The experiment's ``bundle`` stage writes it from the trained models; ``lerobot-eval --policy.path=<bundle>``
(or ``VitalSteeredPolicy.from_pretrained``) loads it, and any method is one ``--policy.mode`` override away.
Weights can be stored in float16 to halve the download; they are cast back to the modules' float32
parameters on loading, so only the storage changes.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from lerobot_vital.world_model.cache import swap_in_dir, write_json_atomic

DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


WEIGHTS_FILE = "model.safetensors"


def cast_safetensors(directory: str | Path, dtype: str) -> int:
    """Rewrite every model weights file (``model.safetensors``) under ``directory`` in ``dtype``.

    Only floating tensors are cast; processor state (normalisation statistics) stays as it is, as do each
    file's metadata. Returns the number of tensors cast.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {list(DTYPES)}, got {dtype!r}")
    target, cast = DTYPES[dtype], 0
    for path in sorted(Path(directory).rglob(WEIGHTS_FILE)):
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata()
        tensors = load_file(str(path))
        for key, value in tensors.items():
            if value.is_floating_point() and value.dtype != target:
                tensors[key] = value.to(target).contiguous()
                cast += 1
        tmp = path.with_suffix(".tmp")
        save_file(tensors, str(tmp), metadata=metadata)
        os.replace(tmp, path)
    return cast


def _drop_source_paths(bundle: Path) -> None:
    """Clear ``pretrained_path`` in the parts' configs: a resumed ``lerobot-train`` records the local
    checkpoint it resumed from, which means nothing on another machine."""
    for config in bundle.glob("*/config.json"):
        data = json.loads(config.read_text())
        if data.get("pretrained_path") is not None:
            data["pretrained_path"] = None
            config.write_text(json.dumps(data, indent=4) + "\n")


def replace_part(bundle: str | Path, part: str, source: str | Path, config_field: str | None = None) -> bool:
    """Make ``<bundle>/<part>`` (a component directory such as ``visual_verifier``) a copy of ``source``.

    The copy is written beside the part and swapped in, so an interrupted call leaves the old part in
    place. ``config_field``: the bundle config's path field naming the part (``tactile_world_model_path``
    for a part the bundle did not have), set to ``part`` once the copy is in place. Returns False (and
    writes nothing) when the part already holds exactly ``source``'s files and the field names it.
    """
    bundle, source = Path(bundle), Path(source)
    if not (bundle / "config.json").is_file():
        raise FileNotFoundError(f"bundle: {bundle} has no config.json (not a steered-policy directory)")
    if not (source / "config.json").is_file():
        raise FileNotFoundError(f"source: {source} has no config.json (not a component directory)")
    target = bundle / part
    config = json.loads((bundle / "config.json").read_text())
    named = config_field is None or config.get(config_field) == part
    files = sorted(p.relative_to(source) for p in source.rglob("*") if p.is_file())
    same = target.is_dir() and files == sorted(
        p.relative_to(target) for p in target.rglob("*") if p.is_file()
    )
    if same and all((source / f).read_bytes() == (target / f).read_bytes() for f in files):
        if named:
            return False
    else:
        tmp = target.with_name(target.name + ".partial")
        if tmp.exists():
            shutil.rmtree(tmp)
        shutil.copytree(source, tmp)
        swap_in_dir(tmp, target)
    if not named:
        write_json_atomic(bundle / "config.json", {**config, config_field: part})
    return True


def write_bundle(
    output_dir: str | Path,
    *,
    base_policy_path: str | Path,
    world_model_path: str | Path,
    visual_verifier_path: str | Path,
    tactile_verifier_path: str | Path,
    phase_plan_path: str | Path,
    dtype: str = "float16",
    device: str = "cpu",
    **config_overrides,
) -> Path:
    """Load the trained parts into a ``VitalSteeredPolicy`` (mode ``vital``) and save it to ``output_dir``.

    The directory is written beside its destination and renamed into place, so an interrupted call never
    leaves a half-written bundle and an existing one is only replaced by a complete one.
    """
    from lerobot_vital.policies.vital_steered import VitalSteeredConfig, VitalSteeredPolicy

    for name, path in (
        ("base_policy_path", base_policy_path),
        ("world_model_path", world_model_path),
        ("visual_verifier_path", visual_verifier_path),
        ("tactile_verifier_path", tactile_verifier_path),
        ("phase_plan_path", phase_plan_path),
    ):
        if not Path(path).exists():
            raise FileNotFoundError(f"{name}: {path} does not exist")
    config = VitalSteeredConfig(
        base_policy_path=str(base_policy_path),
        world_model_path=str(world_model_path),
        visual_verifier_path=str(visual_verifier_path),
        tactile_verifier_path=str(tactile_verifier_path),
        phase_plan_path=str(phase_plan_path),
        mode="vital",
        device=device,
        push_to_hub=False,
        **config_overrides,
    )
    policy = VitalSteeredPolicy(config)
    output_dir = Path(output_dir)
    tmp = output_dir.with_name(output_dir.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    policy.save_pretrained(tmp)
    _drop_source_paths(tmp)
    if dtype != "float32":
        cast_safetensors(tmp, dtype)
    swap_in_dir(tmp, output_dir)
    return output_dir
