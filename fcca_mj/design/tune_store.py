"""Where a tuning run keeps its files, and the writes that keep them whole.

A version is never edited in place; <root> defaults to runs/tune, <runs_root> to runs/train:

    <root>/<run>/run.json                      config, designer, seeds, chosen per iteration, state
                                               (running | waiting | finished | failed)
    <root>/<run>/iter_<k>/iteration.json       the iteration's record; written last: iteration complete
    <root>/<run>/iter_<k>/cand_<j>/            reward.py, eval.json, components.json, result.json,
                                               prompt.md, response.md, attempt_<a>/..., attempts.json,
                                               design.json, done; policy.zip (+ vecnormalize.pkl) and
                                               train_log.csv if chosen
    <runs_root>/<run>/iter_<k>/cand_<j>/       the training run dir (TensorBoard, checkpoints, train_log.csv)

A candidate is built in `iter_<k>/.cand_<j>.partial/` and renamed to `cand_<j>` (one `os.replace`)
once its `result.json` and `done` marker are written, so `cand_<j>` exists only complete; every JSON
is written through a temporary file and a rename.
"""

from __future__ import annotations

import json
import os
from pathlib import Path


def read_json(path: str | Path) -> dict:
    return json.loads(Path(path).read_text(encoding="utf-8"))


def write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def iter_dir(run_dir: Path, k: int) -> Path:
    return run_dir / f"iter_{k}"


def cand_dir(run_dir: Path, k: int, j: int) -> Path:
    return iter_dir(run_dir, k) / f"cand_{j}"


def staging_dir(run_dir: Path, k: int, j: int) -> Path:
    return iter_dir(run_dir, k) / f".cand_{j}.partial"


def is_complete(cand: Path) -> bool:
    return (cand / "done").is_file() and (cand / "result.json").is_file()


def completed_iteration(run_dir: Path, k: int) -> dict | None:
    """Iteration k's record, or None while it is not complete (its iteration.json is written last)."""
    path = iter_dir(run_dir, k) / "iteration.json"
    return read_json(path) if path.exists() else None


def move_aside(path: Path) -> Path:
    """Rename an unusable leftover out of the way (never deleted: it may hold hours of training)."""
    n = 1
    while (dest := path.with_name(f"{path.name}.stale-{n}")).exists():
        n += 1
    os.replace(path, dest)
    return dest
