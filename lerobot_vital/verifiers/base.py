"""Common machinery of the verifier backends: a config registry, saving / loading / Hub upload.

Every backend saves to a directory holding ``config.json`` (a ``"type"`` key naming the backend plus the
backend's config fields) and ``model.safetensors``. The trained progress reward model is a LeRobot
``PreTrainedRewardModel`` and saves through LeRobot's own ``RewardModelConfig`` registry; every other backend
saves through :class:`VerifierConfig` here, which follows the same layout.
"""

from __future__ import annotations

import builtins
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import draccus
from huggingface_hub import hf_hub_download
from huggingface_hub.constants import CONFIG_NAME, SAFETENSORS_SINGLE_FILE
from lerobot.utils.hub import HubMixin
from safetensors.torch import load_model, save_file
from torch import nn

logger = logging.getLogger(__name__)

C = TypeVar("C", bound="VerifierConfig")
M = TypeVar("M", bound="PretrainedVerifierMixin")


@dataclass
class VerifierConfig(draccus.ChoiceRegistry):
    """Base of the backend configs saved as ``config.json``; the subclass's registered name is its ``type``."""

    @property
    def type(self) -> str:
        return self.get_choice_name(self.__class__)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict including the ``type`` key."""
        return draccus.encode(self, VerifierConfig)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "config") -> VerifierConfig:
        """Build the registered subclass named by ``data["type"]``."""
        if "type" not in data:
            raise KeyError(f"{where}: missing key 'type' (one of {sorted(cls.get_known_choices())})")
        name = data["type"]
        if name not in cls.get_known_choices():
            raise ValueError(
                f"{where}: unknown verifier type {name!r}; known: {sorted(cls.get_known_choices())}"
            )
        sub = cls.get_choice_class(name)
        fields = {k: v for k, v in data.items() if k != "type"}
        return draccus.decode(sub, fields)


def resolve_file(path_or_repo: str | Path, filename: str, revision: str | None = None) -> Path:
    """``filename`` inside a local directory, else downloaded from a Hub repo of that id."""
    local = Path(path_or_repo)
    if local.is_dir():
        if not (local / filename).is_file():
            raise FileNotFoundError(f"{filename} not found in {local.resolve()}")
        return local / filename
    text = str(path_or_repo)
    if local.exists() or text.startswith((".", "/", "~")) or text.count("/") != 1:
        raise FileNotFoundError(f"{path_or_repo}: not a saved verifier directory nor a Hub repo id")
    return Path(hf_hub_download(repo_id=str(path_or_repo), filename=filename, revision=revision))


def read_config_json(path_or_repo: str | Path, revision: str | None = None) -> dict[str, Any]:
    """The saved ``config.json`` of a verifier directory or Hub repo, as a dict."""
    file = resolve_file(path_or_repo, CONFIG_NAME, revision)
    with open(file) as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError(f"{file}: expected a JSON object")
    return data


class PretrainedVerifierMixin(HubMixin):
    """``save_pretrained`` / ``from_pretrained`` / ``push_to_hub`` for ``nn.Module`` verifiers.

    Subclasses set ``config_class`` and take their config as the only positional constructor argument.
    Parameters listed in ``_frozen_prefixes`` (pretrained backbones loaded by the constructor) are not
    written to ``model.safetensors`` unless ``save_frozen`` is set on the config.
    """

    config_class: builtins.type[VerifierConfig]
    config: VerifierConfig
    _frozen_prefixes: tuple[str, ...] = ()

    def _state_to_save(self) -> dict[str, Any]:
        assert isinstance(self, nn.Module)
        state = self.state_dict()
        if getattr(self.config, "save_frozen", True):
            return state
        return {k: v for k, v in state.items() if not k.startswith(self._frozen_prefixes)}

    def _save_pretrained(self, save_directory: Path) -> None:
        with open(save_directory / CONFIG_NAME, "w") as f:
            json.dump(self.config.to_dict(), f, indent=4)
        state = {k: v.detach().contiguous() for k, v in self._state_to_save().items()}
        save_file(state, str(save_directory / SAFETENSORS_SINGLE_FILE), metadata={"format": "pt"})

    @classmethod
    def from_pretrained(
        cls: builtins.type[M],
        pretrained_name_or_path: str | Path,
        *,
        revision: str | None = None,
        map_location: str = "cpu",
        **config_overrides: Any,
    ) -> M:
        """Load a directory written by ``save_pretrained`` (or a Hub repo with the same files)."""
        data = read_config_json(pretrained_name_or_path, revision)
        data.update(config_overrides)
        config = VerifierConfig.from_dict(data, where=f"{pretrained_name_or_path}/{CONFIG_NAME}")
        if not isinstance(config, cls.config_class):
            raise TypeError(
                f"{pretrained_name_or_path}: saved type {config.type!r} is not a {cls.__name__} "
                f"(expects {cls.config_class.__name__})"
            )
        model = cls(config)  # type: ignore[call-arg]
        weights = resolve_file(pretrained_name_or_path, SAFETENSORS_SINGLE_FILE, revision)
        strict = getattr(config, "save_frozen", True) or not cls._frozen_prefixes
        missing, unexpected = load_model(model, str(weights), strict=False, device=map_location)
        missing = [k for k in missing if strict or not k.startswith(cls._frozen_prefixes)]
        if missing or unexpected:
            raise RuntimeError(f"{weights}: missing keys {missing[:8]}, unexpected keys {unexpected[:8]}")
        model.eval()
        return model
