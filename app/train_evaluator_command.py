"""`egoprimo train-evaluator`: train the text-motion evaluator, say where it wrote and how well it retrieves."""

from __future__ import annotations

from pathlib import Path

from engine.evaluator import train_evaluator


def train_evaluator_command(data: list[Path], out: Path, steps: int = 3000, batch_size: int = 64, lr: float = 1e-4,
                            preset: str = "small", threads: int | None = None, seed: int = 0) -> int:
    result = train_evaluator(data, out, steps=steps, batch_size=batch_size, lr=lr, preset=preset, seed=seed,
                             threads=threads)
    print(f"trained {result.step} steps, last loss {result.last_loss:.4f}")
    print(f"evaluator:  {result.out_dir} ({result.weights.name}, {result.config.name})")
    print(f"loss log:   {result.log}")
    print(f"retrieval:  {result.retrieval_path}")
    return 0
