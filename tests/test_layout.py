"""The package's folders are its areas, layered one way: sim -> task -> baselines -> rl -> design, deploy on rl.

Read from the source (every import, also the ones inside functions), so a new import that reaches up a
layer fails here with the line that adds it, instead of surfacing later as an import cycle or as a heavy
`fcca-mj --help`.
"""

import ast
from collections import Counter
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fcca_mj"
README = PACKAGE.parent / "README.md"

# what each area may import besides itself and the shared top-level modules (`fcca_mj`, `config`, ...)
ALLOWED = {
    "sim": set(),
    "task": {"sim"},
    "baselines": {"sim", "task"},
    "rl": {"sim", "task", "baselines"},
    "design": {"sim", "task", "baselines", "rl"},
    "deploy": {"sim", "task", "baselines", "rl"},
}
# the imports that reach up or across anyway, each for a reason its area's __init__.py states
EXCEPTIONS = {
    # the worlds are built from the scenario's config and episodes (the wheeled diagnostics load one)
    ("sim", "fcca_mj.task.scenario"),
    # FCCAEnv.render draws a frame with the video renderer, imported only when a frame is asked for
    ("fcca_mj.task.env", "fcca_mj.deploy.render"),
    # train loads the reward file it is given
    ("fcca_mj.rl.train", "fcca_mj.design.reward_api"),
}
NEW_AREAS = ("task", "rl", "design", "deploy")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def area_of(module: str) -> str | None:
    """The area folder a dotted fcca_mj module lives in; None for the top-level package and its modules."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (PACKAGE / parts[1]).is_dir() and parts[1] != "data" else None


def imported_modules(path: Path) -> list[tuple[str, int]]:
    """(fcca_mj module, line) for every import in the file; `from a import b` counts b when b is a module."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.module, node.lineno))
            base = PACKAGE.parent.joinpath(*node.module.split("."))
            found += [(f"{node.module}.{a.name}", node.lineno) for a in node.names
                      if (base / f"{a.name}.py").exists() or (base / a.name).is_dir()]
    return [(name, line) for name, line in found if name.split(".")[0] == "fcca_mj"]


def violations() -> list[str]:
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        source = module_name(path)
        area = area_of(source)
        if area is None:  # the command line and the shared modules may use every area
            continue
        for target, line in imported_modules(path):
            to = area_of(target)
            if to is None or to == area or to in ALLOWED[area]:
                continue
            if (source, target) in EXCEPTIONS or (area, target) in EXCEPTIONS:
                continue
            bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {area} imports {target}")
    return bad


def test_every_area_imports_only_the_layers_below_it():
    assert violations() == []


def test_every_exception_is_still_needed():
    """An exception nothing uses any more is a stale line in this file and in the area's docstring."""
    used = set()
    for path in PACKAGE.rglob("*.py"):
        source = module_name(path)
        for target, _ in imported_modules(path):
            used |= {(source, target), (area_of(source), target)}
    assert EXCEPTIONS <= used, EXCEPTIONS - used


@pytest.mark.parametrize("area", NEW_AREAS)
def test_an_area_package_imports_nothing_and_names_each_of_its_modules(area):
    """Importing `fcca_mj.task` to reach `observe` must not load the rest (the robot runner, `--help`)."""
    init = PACKAGE / area / "__init__.py"
    tree = ast.parse(init.read_text())
    assert len(tree.body) == 1 and isinstance(tree.body[0], ast.Expr), f"{init} is more than its docstring"
    doc = ast.get_docstring(tree)
    modules = {p.stem for p in (PACKAGE / area).glob("*.py") if p.stem != "__init__"}
    modules |= {f"{p.name}/" for p in (PACKAGE / area).iterdir() if (p / "__init__.py").exists()}
    assert {m for m in modules if f"`{m}`" not in doc} == set()


def test_the_readme_code_layout_lists_every_module():
    """One tree line per module (a name used in two folders, such as `scripted.py`, is listed twice)."""
    section = README.read_text().split("## Code layout", 1)[1].split("\n## ", 1)[0]
    names = Counter(p.name for p in PACKAGE.rglob("*.py") if p.name != "__init__.py")
    assert {name: n for name, n in names.items() if section.count(f" {name} ") < n} == {}
