"""all-MiniLM-L6-v2 (a 6-layer BERT, width 384) in plain torch, read from its Hugging Face folder.

The same network as transformers' BertModel with this model's config.json (post-norm
layers, 12 heads, exact-erf GELU, LayerNorm eps 1e-12, absolute positions, token type
0), without importing transformers: that import alone took ~3 s of every start of the
app's model process. (engine/encoders/text.py reads the tokenizer, the folder's
tokenizer.json, with the `tokenizers` library, which transformers' fast tokenizer
runs.) tests/test_encoders.py checks the sentence vectors against sentence-transformers'.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from safetensors.torch import load_file
from torch import Tensor, nn


class _Layer(nn.Module):
    def __init__(self, width: int, heads: int, hidden: int, eps: float):
        super().__init__()
        self.heads = heads
        self.query, self.key, self.value = (nn.Linear(width, width) for _ in range(3))
        self.attention_out = nn.Linear(width, width)
        self.attention_norm = nn.LayerNorm(width, eps=eps)
        self.intermediate = nn.Linear(width, hidden)
        self.out = nn.Linear(hidden, width)
        self.out_norm = nn.LayerNorm(width, eps=eps)

    def forward(self, x: Tensor, key_mask: Tensor) -> Tensor:
        B, L, D = x.shape  # key_mask (B, L) bool: True on real tokens
        q, k, v = (f(x).view(B, L, self.heads, D // self.heads).transpose(1, 2)
                   for f in (self.query, self.key, self.value))  # (B, H, L, D/H)
        scores = q @ k.transpose(-1, -2) / math.sqrt(D // self.heads)  # (B, H, L, L)
        scores = scores.masked_fill(~key_mask[:, None, None, :], torch.finfo(scores.dtype).min)
        attended = (scores.softmax(dim=-1) @ v).transpose(1, 2).reshape(B, L, D)
        x = self.attention_norm(x + self.attention_out(attended))
        return self.out_norm(x + self.out(nn.functional.gelu(self.intermediate(x))))


class MiniLM(nn.Module):
    """Token ids (B, L) and attention mask (B, L) -> the hidden states of every layer,
    [embeddings (B, L, 384), layer 1, ..., layer 6], as BertModel(output_hidden_states=True)."""

    def __init__(self, config: dict):
        super().__init__()
        width, eps = config["hidden_size"], config["layer_norm_eps"]
        if config.get("hidden_act") != "gelu" or config.get("position_embedding_type", "absolute") != "absolute":
            raise ValueError(f"not a plain BERT: hidden_act {config.get('hidden_act')!r}, "
                             f"position_embedding_type {config.get('position_embedding_type')!r}")
        self.word = nn.Embedding(config["vocab_size"], width)
        self.position = nn.Embedding(config["max_position_embeddings"], width)
        self.token_type = nn.Embedding(config["type_vocab_size"], width)
        self.embedding_norm = nn.LayerNorm(width, eps=eps)
        self.layers = nn.ModuleList(_Layer(width, config["num_attention_heads"], config["intermediate_size"], eps)
                                    for _ in range(config["num_hidden_layers"]))

    def forward(self, ids: Tensor, mask: Tensor) -> list[Tensor]:
        positions = torch.arange(ids.shape[1], device=ids.device)
        x = self.embedding_norm(self.word(ids) + self.position(positions) + self.token_type.weight[0])
        states, mask = [x], mask.bool()
        for layer in self.layers:
            x = layer(x, mask)
            states.append(x)
        return states


# this file's parameter names -> BertModel's, per layer and outside the layers
_LAYER_NAMES = {"query": "attention.self.query", "key": "attention.self.key", "value": "attention.self.value",
                "attention_out": "attention.output.dense", "attention_norm": "attention.output.LayerNorm",
                "intermediate": "intermediate.dense", "out": "output.dense", "out_norm": "output.LayerNorm"}
_NAMES = {"word": "embeddings.word_embeddings", "position": "embeddings.position_embeddings",
          "token_type": "embeddings.token_type_embeddings", "embedding_norm": "embeddings.LayerNorm"}


def _bert_name(name: str) -> str:
    module, _, param = name.rpartition(".")
    if module.startswith("layers."):
        _, index, part = module.split(".")
        return f"encoder.layer.{index}.{_LAYER_NAMES[part]}.{param}"
    return f"{_NAMES[module]}.{param}"


def load_minilm(model_dir: Path) -> MiniLM:
    """The network of a Hugging Face BERT folder (config.json, model.safetensors), in eval mode.
    OSError / KeyError / ValueError / RuntimeError say what is missing or does not fit."""
    model = MiniLM(json.loads((model_dir / "config.json").read_text()))
    weights = {k.removeprefix("bert."): v for k, v in load_file(str(model_dir / "model.safetensors")).items()}
    model.load_state_dict({name: weights[_bert_name(name)] for name in model.state_dict()})
    return model.eval()
