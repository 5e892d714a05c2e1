"""Extract the reward file from a reply: one fenced python block, checked with `ast`.

Only a fenced block tagged `python` (or `py`, `python3`) counts. Fences are found
line by line as in CommonMark (three or more backticks or tildes, indented at most
three spaces, closed by a fence of the same character at least as long); there is
no fallback that guesses code from unfenced text. Several python blocks are
accepted only when exactly one of them defines `compute_reward` at the top level.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass

PYTHON_TAGS = frozenset({"python", "py", "python3"})
ENTRY = "compute_reward"


class CodeBlockError(ValueError):
    """The reply holds no usable code. `kind`: no_code | unclosed | ambiguous | syntax | no_function."""

    def __init__(self, message: str, kind: str, line: int | None = None):
        super().__init__(message)
        self.kind = kind
        self.line = line


@dataclass(frozen=True)
class Fence:
    lang: str  # first word of the info string, lower case ("" when untagged)
    code: str
    line: int  # 1-based line of the opening fence in the reply
    closed: bool


def _fence_open(line: str) -> tuple[str, int, str] | None:
    stripped = line.lstrip(" ")
    indent = len(line) - len(stripped)
    if indent > 3 or not stripped[:3] in ("```", "~~~"):
        return None
    ch = stripped[0]
    n = len(stripped) - len(stripped.lstrip(ch))
    info = stripped[n:].strip()
    if ch == "`" and "`" in info:  # inline code such as ```x```, not a fence
        return None
    return ch * n, indent, info


def _is_close(line: str, fence: str) -> bool:
    stripped = line.lstrip(" ")
    if len(line) - len(stripped) > 3:
        return False
    body = stripped.rstrip()
    return len(body) >= len(fence) and body == fence[0] * len(body)


def fenced_blocks(text: str) -> list[Fence]:
    """All fenced code blocks of a markdown text, in order."""
    lines = text.splitlines()
    blocks: list[Fence] = []
    i = 0
    while i < len(lines):
        opened = _fence_open(lines[i])
        if opened is None:
            i += 1
            continue
        fence, indent, info = opened
        body, j, closed = [], i + 1, False
        while j < len(lines):
            if _is_close(lines[j], fence):
                closed = True
                break
            line = lines[j]
            strip = min(indent, len(line) - len(line.lstrip(" ")))
            body.append(line[strip:])
            j += 1
        lang = info.split()[0].lower() if info else ""
        code = "\n".join(body) + "\n" if body else ""  # each content line keeps its newline
        blocks.append(Fence(lang=lang, code=code, line=i + 1, closed=closed))
        i = j + 1
    return blocks


def _defines_entry(code: str) -> bool:
    return any(line.startswith(f"def {ENTRY}") for line in code.splitlines())


def extract_python(text: str) -> str:
    """The code of the reply's python block; `CodeBlockError` when there is none or it is ambiguous."""
    blocks = fenced_blocks(text)
    python = [b for b in blocks if b.lang in PYTHON_TAGS]
    if not python:
        others = sorted({b.lang or "untagged" for b in blocks})
        hint = f" (found fenced blocks: {', '.join(others)}; tag the reward file's block `python`)" if others else ""
        raise CodeBlockError("the reply contains no fenced python code block: put the whole reward file in one "
                             f"block that starts with ```python and ends with ```{hint}", "no_code")
    closed = [b for b in python if b.closed]
    if not closed:
        b = python[0]
        raise CodeBlockError(f"the python code block that opens at line {b.line} of the reply is never closed with "
                             "``` (was the reply cut off?)", "unclosed", b.line)
    if len(closed) == 1:
        return closed[0].code
    with_entry = [b for b in closed if _defines_entry(b.code)]
    if len(with_entry) == 1:
        return with_entry[0].code
    lines = ", ".join(str(b.line) for b in (with_entry or closed))
    what = f"define {ENTRY}" if with_entry else f"are python blocks but none defines {ENTRY} at the top level"
    raise CodeBlockError(f"the reply has {len(closed)} python blocks; those at lines {lines} {what}: "
                         "send exactly one block with the complete reward file", "ambiguous")


def find_python(text: str) -> str | None:
    """Like `extract_python` but None instead of an error (for `DesignReply.source`)."""
    try:
        return extract_python(text)
    except CodeBlockError:
        return None


def check_python(source: str, filename: str = "reward.py") -> ast.Module:
    """Parse with `ast` and require a top-level `compute_reward(obs)`; `CodeBlockError` otherwise."""
    try:
        tree = ast.parse(source, filename=filename)
    except SyntaxError as err:
        where = f"line {err.lineno}" + (f", column {err.offset}" if err.offset else "")
        text = f": {err.text.strip()}" if err.text and err.text.strip() else ""
        raise CodeBlockError(f"syntax error in {filename} at {where}: {err.msg}{text}", "syntax", err.lineno) from None
    funcs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == ENTRY]
    if not funcs:
        raise CodeBlockError(f"{filename} defines no top-level function `def {ENTRY}(obs):`", "no_function")
    args = funcs[-1].args
    if len(args.posonlyargs) + len(args.args) < 1 and args.vararg is None:
        raise CodeBlockError(f"{filename} line {funcs[-1].lineno}: {ENTRY} must take one argument, `obs`",
                             "no_function", funcs[-1].lineno)
    return tree


def extract_reward_source(text: str, filename: str = "reward.py") -> str:
    """The checked reward source of a reply (`extract_python` + `check_python`)."""
    source = extract_python(text)
    check_python(source, filename)
    return source
