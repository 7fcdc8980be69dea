"""The package follows the data flow: no module imports one from a later stage (docs/architecture.md).

The rule is the layer list below; a module may import modules of its own layer or lower ones, at
module level. Imports inside functions are allowed only where `LAZY` names them, with the reason,
so that an arrow against the flow or a cycle cannot hide in a function body.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# Lower layers first: each is what the later ones build on, in the order the pipeline runs.
LAYERS = [
    [
        "mdlt",
        "mdlt.config",
        "mdlt.fileio",
        "mdlt.workers",
        "mdlt.data",
        "mdlt.data.schema",
        "mdlt.data.safe_pickle",
        "mdlt.data.motion",
        "mdlt.robot.safety",
    ],  # foundations
    ["mdlt.data.*", "mdlt.skeleton", "mdlt.audio", "mdlt.audio.*", "mdlt.robot", "mdlt.robot.*"],  # data, robot
    [
        "mdlt.retarget",
        "mdlt.pose_figure",
        "mdlt.sync",
        "mdlt.folds",
        "mdlt.inspection",
        "mdlt.metrics",
        "mdlt.baselines",
    ],  # tables, scores
    ["mdlt.deploy", "mdlt.deploy.*"],  # the robot's side
    ["mdlt.models", "mdlt.models.*"],  # the two variants
    ["mdlt.checkpoint", "mdlt.generate"],  # saved and run models
    ["mdlt.train", "mdlt.train.*"],
    ["mdlt.evaluate"],
    ["mdlt.report", "mdlt.report.*", "mdlt.stream", "mdlt.dance", "mdlt.dance_range"],  # what users see
    ["mdlt.project", "mdlt.cli", "mdlt.cli.*"],  # the whole tree, the command
]
# (module, imported module) pairs allowed inside functions, with the reason.
LAZY = {
    ("mdlt.cli.data", "*"): "a subcommand imports what it needs when it runs, so `mdlt --help` starts fast",
    ("mdlt.cli.models", "*"): "the same",
    ("mdlt.cli.tables", "*"): "the same",
    ("mdlt.data.phantomdance", "mdlt.skeleton"): "skeleton loads torch and smplx, which checking files does not need",
}


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")


def layer_of(module: str) -> int:
    for index, names in enumerate(LAYERS):
        for name in names:
            if module == name or (name.endswith(".*") and module.startswith(name[:-1])):
                return index
    raise AssertionError(f"{module} is in no layer of tests/test_architecture.py: add it where it belongs")


def imports(path: Path) -> tuple[set[str], set[str]]:
    """The mdlt modules `path` imports at module level, and inside functions."""
    tree = ast.parse(path.read_text())
    top, nested = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mdlt":
            names = {node.module}
        elif isinstance(node, ast.Import):
            names = {alias.name for alias in node.names if alias.name.split(".")[0] == "mdlt"}
        else:
            continue
        (top if node in tree.body else nested).update(names)
    return top, nested


MODULES = sorted(SRC.joinpath("mdlt").rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=module_name)
def test_no_module_imports_a_later_stage(path: Path) -> None:
    module = module_name(path)
    top, nested = imports(path)
    later = sorted(name for name in top | nested if layer_of(name) > layer_of(module))
    assert not later, f"{module} (layer {layer_of(module)}) imports the later {later}"
    hidden = sorted(name for name in nested if (module, name) not in LAZY and (module, "*") not in LAZY)
    assert not hidden, f"{module} imports {hidden} inside a function: import it at the top, or list why in LAZY"


def test_the_rule_can_fail() -> None:
    """The checker sees an arrow against the flow (train -> evaluate) and a function-level import."""
    assert layer_of("mdlt.evaluate") > layer_of("mdlt.train") > layer_of("mdlt.models.transformer")
    probe = SRC / "mdlt" / "_probe_for_the_test.py"
    try:
        probe.write_text("from mdlt.models import build_model\n\ndef f():\n    from mdlt.evaluate import x\n")
        top, nested = imports(probe)
        assert top == {"mdlt.models"} and nested == {"mdlt.evaluate"}
    finally:
        probe.unlink()


def test_params_yaml_is_read_in_one_module() -> None:
    """Only mdlt.project reads params.yaml; the commands hand each library function its section's dataclass."""
    for path in MODULES:
        top, nested = imports(path)
        if "mdlt.project" in top | nested:
            assert module_name(path).startswith("mdlt.cli"), f"{module_name(path)} imports mdlt.project"
    yaml_readers = {module_name(p) for p in MODULES if re.search(r"^\s*import yaml", p.read_text(), re.M)}
    assert yaml_readers == {"mdlt.project"}
    # The typed reader: params.yaml's sections (project) and a checkpoint's stored model config (models).
    section_readers = {module_name(p) for p in MODULES if "read_section(" in p.read_text()}
    assert section_readers == {"mdlt.config", "mdlt.project", "mdlt.models"}


def test_importing_mdlt_changes_nothing_in_the_process() -> None:
    """Every module imported in a fresh interpreter leaves os.environ as it was: the run's settings are
    applied by the command (`configure_process`), not by an import."""
    import json
    import os
    import subprocess
    import sys

    from mdlt.workers import PROCESS_ENVIRONMENT

    names = [module_name(path) for path in MODULES if path.name != "__main__.py"]
    script = (
        "import importlib, json, os, sys\nbefore = dict(os.environ)\n"
        f"for name in {names!r}:\n    importlib.import_module(name)\n"
        "print(json.dumps([k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)]))"
    )
    env = {k: v for k, v in os.environ.items() if k not in PROCESS_ENVIRONMENT}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_command_applies_the_process_settings() -> None:
    """`mdlt` (here `mdlt --version`) sets PROCESS_ENVIRONMENT before it parses its arguments."""
    import os
    import subprocess
    import sys

    from mdlt.workers import PROCESS_ENVIRONMENT

    env = {k: v for k, v in os.environ.items() if k not in PROCESS_ENVIRONMENT}
    script = (
        "import os\nfrom mdlt.cli import main\ntry:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
        f"print(all(os.environ[k] == v for k, v in {dict(PROCESS_ENVIRONMENT)!r}.items()))"
    )
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "True"


def test_no_module_is_over_400_lines() -> None:
    """A module a reader takes in whole: past 400 lines, split it where its parts meet."""
    long = {module_name(p): n for p in MODULES if (n := len(p.read_text().splitlines())) > 400}
    assert not long, f"modules over 400 lines: {long}"
