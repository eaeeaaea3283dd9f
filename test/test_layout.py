"""The package's structure: folders by role, imports only in the allowed direction
(core <- filters <- pipeline <- nodes and cli; sim and eval on the development side only)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = "orca_estimator"

# What ships to the lab PC and what it may import. Anything not listed is development-side.
SHIPPING = {
    "core": {"core"},
    "filters": {"core", "filters"},
    "track": set(),
    "commands": {"core"},
    "realtime": set(),
    "waiting": set(),
    "pipeline": {"core", "filters", "commands", "waiting"},
    "bag": {"bag"},
    "bridge": {"bridge"},
    "msg_adapters": {"core", "filters", "bag", "msg_adapters"},
    "offline": {"core", "filters", "commands", "pipeline", "bag", "offline", "track",
                "msg_adapters"},
    "nodes.estimator_node": {"core", "filters", "commands", "pipeline", "realtime",
                             "msg_adapters", "nodes"},
    "nodes.recorder": {"bag", "msg_adapters", "nodes"},
    "nodes.player": {"bag", "msg_adapters", "nodes"},
    "nodes.bridge_node": {"bridge", "msg_adapters", "nodes"},
    "nodes.estimator_params": {"core", "pipeline", "msg_adapters"},
    "nodes.runner": {"core"},  # core.names: every node names the parameters it ignores
    "control": {"core", "track", "control"},
    "nodes.mpc_node": {"core", "control", "track", "msg_adapters", "nodes"},
    "nodes.viz_node": {"core", "track", "msg_adapters", "nodes"},
}
DEVELOPMENT = {"sim", "eval"}
CLI = {"cli"}


def _module(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of the project modules a file imports (relative ones resolved)."""
    mod = _module(path)
    pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)  # from pkg import module
    return {n for n in out if n.split(".")[0] in (PKG, "msg_adapters")}


def _role(module: str) -> str:
    """'orca_estimator.filters.thesis_ekf' -> 'filters'; a shipping node keeps its name;
    msg_adapters is a role of its own."""
    parts = module.split(".")
    if parts[0] == "msg_adapters":
        return "msg_adapters"
    if len(parts) == 1:
        return ""
    if parts[1] == "nodes" and len(parts) > 2:
        return f"nodes.{parts[2]}"
    return parts[1]


def _files():
    for top in (PKG, "msg_adapters"):
        yield from sorted((ROOT / top).rglob("*.py"))


def test_imports_go_in_the_allowed_direction():
    bad = []
    for path in _files():
        mine = _role(_module(path))
        for target in _imports(path):
            theirs = _role(target)
            if not theirs or theirs == mine:
                continue
            base = theirs.split(".")[0]
            if mine in SHIPPING:
                allowed = SHIPPING[mine]
                if theirs not in allowed and base not in allowed:
                    bad.append(f"{_module(path)} imports {target}")
            elif base in CLI or theirs.startswith("nodes."):
                if mine not in CLI and not mine.startswith("nodes."):
                    bad.append(f"{_module(path)} (development side) imports {target}")
    assert not bad, "\n".join(bad)


def test_nothing_that_ships_imports_the_simulator_or_the_evaluation():
    for path in _files():
        mine = _role(_module(path))
        if mine not in SHIPPING:
            continue
        for target in _imports(path):
            assert _role(target).split(".")[0] not in DEVELOPMENT, (_module(path), target)


def test_every_module_has_a_role_and_few_sit_at_the_top():
    top = sorted(p.name for p in (ROOT / PKG).glob("*.py"))
    assert len(top) <= 10, top
    known = set(SHIPPING) | DEVELOPMENT | CLI | {"nodes", "data"}
    for path in _files():
        role = _role(_module(path))
        assert role in known or role.split(".")[0] in known or role == "", _module(path)


def test_the_checker_sees_a_forbidden_import(tmp_path):
    """The direction test could fail: a filter importing the simulator is caught."""
    fake = ROOT / PKG / "filters" / "_layout_probe.py"
    fake.write_text("from orca_estimator.sim.plant import OrcaPlant\nfrom ..eval import accuracy\n")
    try:
        found = {_role(t) for t in _imports(fake)}
        assert {"sim", "eval"} <= found
    finally:
        fake.unlink()


def test_no_file_narrates_history():
    """Comments and docs say why, not when: no issue numbers or release history."""
    import re

    pattern = re.compile(r"\bissues? #?\d+|\(#\d+\)|#\d+'s|\bprevious release|\bfirst release"
                         r"|\bused to diverge|\bre-measured for\b", re.IGNORECASE)
    skip = {".git", ".venv", "node_modules", "out", "build", ".pytest_cache", ".ruff_cache"}
    hits = []
    for path in ROOT.rglob("*"):
        if skip & set(path.relative_to(ROOT).parts) or not path.is_file():
            continue
        if path.suffix not in {".py", ".md", ".yaml", ".txt", ".toml", ".cfg"}:
            continue
        if path.name == "test_layout.py":
            continue
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not hits, "\n".join(hits)
