"""Replay designer: the stored replies of an earlier run, in order, without a network.

A run directory holds `iter_<k>/cand_<j>/` per design step (see `write_attempts`):
`attempt_<a>/response.md` for every attempt that got a reply, or only a top-level
`response.md`. For a request (iteration k, candidate j) the designer returns the
replies of `iter_<k>/cand_<j>` one after the other (the first ask, then each repair);
attempts that originally failed in the API left no reply and are skipped, so the
replayed conversation matches the original one. When the stored replies of that
step are used up, `ReplayExhausted` (a `DesignerError`) says so and stops the run.

No model is called: `is_llm = False`; whether the stored replies came from an LLM is
recorded by the original run, not here.
"""

from __future__ import annotations

import re
from pathlib import Path

from fcca_mj import REWARDS, shipped
from fcca_mj.design.designers.base import DesignerError, DesignReply, DesignRequest, ReplayExhausted
from fcca_mj.design.designers.codeblock import find_python

_ITER = re.compile(r"iter_(\d+)$")
_CAND = re.compile(r"cand_(\d+)$")
_ATTEMPT = re.compile(r"attempt_(\d+)$")


def _numbered(directory: Path, pattern: re.Pattern) -> list[tuple[int, Path]]:
    out = []
    for p in directory.iterdir():
        m = pattern.match(p.name)
        if m and p.is_dir():
            out.append((int(m.group(1)), p))
    return sorted(out)


def stored_replies(cand_dir: Path) -> list[Path]:
    """The reply files of one design step, in the order they were received."""
    attempts = [p / "response.md" for _, p in _numbered(cand_dir, _ATTEMPT) if (p / "response.md").is_file()]
    if attempts:
        return attempts
    single = cand_dir / "response.md"
    return [single] if single.is_file() else []


class ReplayDesigner:
    name = "replay"
    is_llm = False

    def __init__(self, run: str | Path):
        path = shipped(run)  # a stored run here, or a shipped one (`scripted_demo`)
        if not path.is_dir():
            raise DesignerError(f"replay designer: run directory {run} not found (looked in . and {REWARDS})",
                                kind="config")
        self.run_dir = path
        self.replies: dict[tuple[int, int], list[Path]] = {}
        for k, it in _numbered(path, _ITER):
            for j, cand in _numbered(it, _CAND):
                files = stored_replies(cand)
                if files:
                    self.replies[(k, j)] = files
        if not self.replies:
            raise DesignerError(f"replay designer: {path} holds no stored replies "
                                "(expected iter_<k>/cand_<j>/response.md or .../attempt_<a>/response.md)",
                                kind="config")
        self.used: dict[tuple[int, int], int] = {}
        self.model = f"replay:{path.name}"

    def __len__(self) -> int:
        return sum(len(v) for v in self.replies.values())

    def design(self, request: DesignRequest) -> DesignReply:
        key = (int(request.iteration), int(request.candidate))
        files = self.replies.get(key, [])
        n = self.used.get(key, 0)
        if n >= len(files):
            stored = ", ".join(f"iter_{k}/cand_{j} ({len(v)})" for (k, j), v in sorted(self.replies.items()))
            raise ReplayExhausted(
                f"replay designer: no stored reply left for iteration {key[0]}, candidate {key[1]} in {self.run_dir} "
                f"({len(files)} stored, {n} used). The original run ended here or took another path; stored replies: "
                f"{stored}")
        self.used[key] = n + 1
        text = files[n].read_text(encoding="utf-8")
        return DesignReply(text=text, source=find_python(text), model=self.model, usage=None, stop_reason="replay")
