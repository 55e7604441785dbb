"""Tiny random-weight stand-ins for the pretrained text encoders and CLIP (nothing is downloaded)."""

import json
import string
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_vital.steering.interfaces import LatentWorldModel
from lerobot_vital.verifiers.contact_states import CONTACT_DESCRIPTIONS, PHRASE_RELEVANCE
from lerobot_vital.verifiers.task_texts import DEFAULT_PHASE_PLANS


def _vocab() -> list[str]:
    words: set[str] = set()
    texts = [d for ds in CONTACT_DESCRIPTIONS.values() for d in ds] + list(PHRASE_RELEVANCE)
    for plan in DEFAULT_PHASE_PLANS.values():
        texts += [plan["instruction"]] + [p["visual"] for p in plan["phases"]]
    for t in texts:
        words.update(t.lower().replace(",", " , ").split())
    letters = list(string.ascii_lowercase) + [f"##{c}" for c in string.ascii_lowercase]
    specials = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ","]
    return list(dict.fromkeys([*specials, *sorted(words), *letters]))


@pytest.fixture(scope="session")
def tiny_text_encoder_dir(tmp_path_factory) -> str:
    """A 1-layer BERT sentence encoder (hidden 32) with a word-level vocabulary, saved like all-MiniLM."""
    from transformers import BertConfig, BertModel, BertTokenizerFast

    out = tmp_path_factory.mktemp("tiny_minilm")
    tokenizer = BertTokenizerFast(vocab={w: i for i, w in enumerate(_vocab())}, do_lower_case=True)
    torch.manual_seed(0)
    config = BertConfig(
        vocab_size=len(_vocab()),
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        max_position_embeddings=64,
    )
    BertModel(config).save_pretrained(out)
    tokenizer.save_pretrained(out)
    return str(out)


TINY_CLIP = {
    "embed_dim": 16,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 16, "head_width": 16},
    "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}


@pytest.fixture(scope="session")
def tiny_clip_dir(tmp_path_factory) -> str:
    """A folder registering the open_clip architecture ``TinyCLIP-test`` (16-d embeddings)."""
    out = tmp_path_factory.mktemp("tiny_clip_cfg")
    (Path(out) / "TinyCLIP-test.json").write_text(json.dumps(TINY_CLIP))
    return str(out)


# --------------------------------------------------------------------------- toy world model and dataset
FRONT = "observation.images.front"
GEL = "observation.images.gelsight"
STATE = "observation.state"
IMG = 16


class ToyWorldModel(LatentWorldModel):
    """Latents = 4x4 average-pooled pixels (P=16, D=3); ``step`` copies the last frame; ``decode`` upsamples."""

    camera_keys = [FRONT]
    tactile_key = GEL
    block_size = 2
    action_dim = 7

    def __init__(self) -> None:
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(()))  # gives the module a device

    def _tokens(self, x):
        if x.dim() == 5:
            x = x[:, -1]
        return torch.nn.functional.adaptive_avg_pool2d(x, 4).flatten(2).transpose(1, 2)  # (B, 16, 3)

    def encode(self, observation):
        out = {k: self._tokens(observation[k].float()) for k in (FRONT, GEL)}
        out[STATE] = observation[STATE].float()
        return out

    def step(self, latents, actions):
        out = {k: v.clone() for k, v in latents.items()}
        out[STATE] = latents[STATE] + actions.sum(1)[:, :1]
        return out

    def decode(self, latents, keys=None):
        keys = keys or [FRONT, GEL]
        out = {}
        for k in keys:
            grid = latents[k].transpose(1, 2).reshape(-1, 3, 4, 4)
            out[k] = torch.nn.functional.interpolate(grid, size=(IMG, IMG), mode="nearest")
        return out


def _front(goal_right: bool, frac: float) -> np.ndarray:
    img = np.full((IMG, IMG, 3), 230, dtype=np.uint8)
    x0 = 10 if goal_right else 2
    img[4:12, x0 : x0 + 4] = (255, 140, 0) if goal_right else (20, 20, 20)  # the marks
    ex = (
        int(round(2 + frac * 8)) if goal_right else int(round(12 - frac * 8))
    )  # eraser column moves to the goal
    img[12:15, max(ex - 1, 0) : ex + 1] = (40, 40, 200)
    return img


def _gel(level: float) -> np.ndarray:
    img = np.full((IMG, IMG, 3), 40, dtype=np.uint8)
    img[4:12, 4:12] = int(40 + 200 * level)
    return img


@pytest.fixture(scope="session")
def toy_dataset_root(tmp_path_factory) -> str:
    """8 wiping episodes of 12 frames: commanded orange/black x (went right/wrong side) x (firm/light)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(tmp_path_factory.mktemp("toy_ds")) / "wipe"
    img = {"dtype": "image", "shape": (IMG, IMG, 3), "names": ["height", "width", "channels"]}
    features = {
        FRONT: img,
        GEL: img,
        STATE: {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
        "label.contact_state": {"dtype": "int64", "shape": (1,), "names": None},
        "label.progress": {"dtype": "float32", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create("local/toy_wipe", fps=10, features=features, root=root, use_videos=False)
    labels = []
    ep = 0
    for goal in ("orange", "black"):
        for correct in (True, False):
            for firm in (True, False):
                right = (goal == "orange") == correct
                for t in range(12):
                    frac = min(t / 6, 1.0)
                    contact = 0 if t < 3 else (2 if firm else 1)
                    level = 0.0 if contact == 0 else (0.9 if firm else 0.3)
                    progress = frac * (1.0 if correct and firm else 0.0)
                    ds.add_frame(
                        {
                            FRONT: _front(right, frac),
                            GEL: _gel(level),
                            STATE: np.zeros(8, np.float32),
                            "action": np.zeros(7, np.float32),
                            "label.contact_state": np.array([contact], np.int64),
                            "label.progress": np.array([progress], np.float32),
                            "task": f"wipe the {goal} marks",
                        }
                    )
                ds.save_episode()
                labels.append(
                    {
                        "episode_index": ep,
                        "goal": goal,
                        "visual_success": correct,
                        "contact_success": firm,
                    }
                )
                ep += 1
    ds.finalize()
    (root / "meta" / "vital_episode_labels.jsonl").write_text("\n".join(json.dumps(r) for r in labels) + "\n")
    return str(root)


# --------------------------------------------------------------------------- tiny ROBOMETER (Qwen3-VL)
_QWEN_CHAT = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}{% else %}"
    "{% for c in message['content'] %}{% if c['type'] == 'text' %}{{ c['text'] }}"
    "{% elif c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif c['type'] == 'video' %}<|vision_start|><|video_pad|><|vision_end|>{% endif %}{% endfor %}{% endif %}"
    "<|im_end|>\n{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)


@pytest.fixture(scope="session")
def tiny_robometer(tmp_path_factory) -> tuple[str, dict]:
    """A saved Qwen3-VL processor (word-level tokenizer, 16-px patches) and a tiny Qwen3-VL config dict."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, Qwen2VLImageProcessor, Qwen3VLConfig, Qwen3VLProcessor
    from transformers.models.qwen3_vl.video_processing_qwen3_vl import Qwen3VLVideoProcessor

    out = str(tmp_path_factory.mktemp("tiny_qwen3vl"))
    specials = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>"]
    specials += ["<|image_pad|>", "<|video_pad|>", "[UNK]"]
    words = (
        "the task for robot is given trajectory video predict progress at each frame how far along towards "
        "completing a float between 0 and 1 where starting state when completed if not performing same wipe "
        "orange black marks user"
    ).split()
    backend = Tokenizer(
        models.WordLevel(
            vocab={w: i for i, w in enumerate(dict.fromkeys(specials + words))}, unk_token="[UNK]"
        )
    )
    backend.pre_tokenizer = pre_tokenizers.Whitespace()
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend,
        unk_token="[UNK]",
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        additional_special_tokens=specials[1:7],
    )
    image_processor = Qwen2VLImageProcessor(
        patch_size=16, merge_size=2, temporal_patch_size=2, min_pixels=32 * 32, max_pixels=64 * 64
    )
    video_processor = Qwen3VLVideoProcessor(patch_size=16, merge_size=2, temporal_patch_size=2)
    Qwen3VLProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=video_processor,
        chat_template=_QWEN_CHAT,
    ).save_pretrained(out)
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in specials}
    config = Qwen3VLConfig(
        text_config={
            "vocab_size": len(tokenizer) + 5,  # + ROBOMETER's special tokens
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "num_key_value_heads": 1,
            "head_dim": 16,
            "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0, "mrope_section": [2, 3, 3]},
        },
        vision_config={
            "depth": 1,
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_heads": 2,
            "patch_size": 16,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "out_hidden_size": 32,
            "num_position_embeddings": 16,
            "deepstack_visual_indexes": [],
        },
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    return out, config.to_dict()
