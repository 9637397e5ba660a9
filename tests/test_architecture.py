"""wm_bench's architecture: no import cycle, and every import keeps to the layers below.

The checker (tests/_imports.py) reads the sources with ast, so every import counts: module level,
inside functions, under `if TYPE_CHECKING:` and in try/except. Its own behaviour is tested on small
synthetic packages written to tmp_path.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

from tests._imports import Edge, check, find_cycles, layer_violations, module_imports

PACKAGE_DIR = Path(__file__).parents[1] / "wm_bench"

# Tiers, lowest first. A module may import its own group and any group of a lower tier, never a
# peer group of its own tier nor anything above.
LAYERS: list[list[str]] = [
    # 0: errors, geometry, executors, the heap settings, distinct rows: import nothing of wm_bench.
    ["wm_bench.errors", "wm_bench.geometry", "wm_bench.exec", "wm_bench.conf", "wm_bench.jitcache", "wm_bench.heap",
     "wm_bench.distinct"],
    # 1: data storage and access.
    ["wm_bench.data"],
    # 2: predictors, metrics and the simulator: peers that know only data.
    ["wm_bench.models", "wm_bench.metrics", "wm_bench.sim"],
    # 3: visualisation.
    ["wm_bench.viz"],
    # 4: static (open-loop) evaluation.
    ["wm_bench.evaluation"],
    # 5: the GAMMA predictor needs both the models' Predictor protocol and the simulator's kernels.
    ["wm_bench.closedloop.gamma_predictor"],
    # 6: planning: planners, budgets, history.
    ["wm_bench.closedloop.planning"],
    # 7: collection: data generation.
    ["wm_bench.closedloop.collection"],
    # 8: the episode loop.
    ["wm_bench.closedloop.episode"],
    # 9: results and summaries.
    ["wm_bench.closedloop.summary"],
    # 10: the run orchestration.
    ["wm_bench.closedloop.runner"],
    # 11: reports.
    ["wm_bench.report"],
    # 12: the study: its steps as commands, then the report.
    ["wm_bench.study"],
    # 13: command-line entry points.
    ["wm_bench.cli"],
]

# Namespace packages: anyone may import them, and they import nothing of the package.
ROOTS = {"wm_bench", "wm_bench.closedloop"}


def test_package_has_no_cycle_and_keeps_its_layers() -> None:
    problems = check(PACKAGE_DIR, "wm_bench", LAYERS, ROOTS)
    assert not problems, f"{len(problems)} architecture problems:\n" + "\n".join(problems)


# --- The checker on synthetic packages -----------------------------------------------------------


def write_package(root: Path, files: dict[str, str]) -> Path:
    """Write files (paths relative to root, e.g. "pkg/a.py") and return root / "pkg"."""
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return root / "pkg"


def targets(graph: dict[str, list[Edge]], module: str) -> list[str]:
    return [e.target for e in graph[module]]


# Two tiers over a small package: pkg.low below the peers pkg.left and pkg.right.
SYNTH_LAYERS = [["pkg.low"], ["pkg.left", "pkg.right"], ["pkg.top"]]
SYNTH_ROOTS = {"pkg"}


def test_cycle_through_an_import_inside_a_function_is_found(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "import pkg.b\n",
            "pkg/b.py": "def f():\n    from pkg import a\n    return a\n",
        },
    )
    graph = module_imports(pkg, "pkg")
    assert graph["pkg.b"] == [Edge("pkg.a", 2, pkg / "b.py")]
    assert find_cycles(graph) == [["pkg.a", "pkg.b", "pkg.a"]]
    problems = check(pkg, "pkg", [["pkg.a", "pkg.b"]], SYNTH_ROOTS)
    assert any(p.startswith("import cycle pkg.a -> pkg.b -> pkg.a") for p in problems), problems


def test_cycle_through_type_checking_is_found(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from pkg.b import thing\n",
            "pkg/b.py": (
                "from typing import TYPE_CHECKING\n"
                "thing = 1\n"
                "if TYPE_CHECKING:\n"
                "    from pkg.c import Other\n"
            ),
            "pkg/c.py": "try:\n    from pkg.a import x\nexcept ImportError:\n    x = None\n",
        },
    )
    graph = module_imports(pkg, "pkg")
    assert targets(graph, "pkg.a") == ["pkg.b"]
    assert targets(graph, "pkg.b") == ["pkg.c"]
    assert targets(graph, "pkg.c") == ["pkg.a"]
    assert find_cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]


def test_self_import_is_a_cycle(tmp_path: Path) -> None:
    pkg = write_package(tmp_path, {"pkg/__init__.py": "", "pkg/a.py": "def f():\n    import pkg.a\n"})
    assert find_cycles(module_imports(pkg, "pkg")) == [["pkg.a", "pkg.a"]]


def test_upward_import_is_a_violation(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/low.py": "def f():\n    from pkg.top import run\n",
            "pkg/top.py": "def run():\n    pass\n",
        },
    )
    problems = check(pkg, "pkg", SYNTH_LAYERS, SYNTH_ROOTS)
    assert problems == [
        f"{pkg / 'low.py'}:2: upward import: pkg.low -> pkg.top (tier 0 pkg.low imports tier 2 pkg.top)"
    ]


def test_peer_import_is_a_violation(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/low.py": "",
            "pkg/left/__init__.py": "",
            "pkg/left/x.py": "from pkg.right.y import Y\nfrom pkg.left import z\n",
            "pkg/left/z.py": "",
            "pkg/right/__init__.py": "",
            "pkg/right/y.py": "import pkg.low\nY = 1\n",
        },
    )
    problems = check(pkg, "pkg", SYNTH_LAYERS, SYNTH_ROOTS)
    assert problems == [
        f"{pkg / 'left' / 'x.py'}:1: peer import: pkg.left.x -> pkg.right.y "
        "(tier 1 pkg.left imports tier 1 pkg.right)"
    ]


def test_clean_layered_package_has_no_problem(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": '"""Root: imports nothing of the package."""\nimport os\n',
            "pkg/low.py": "import json\n",
            "pkg/left/__init__.py": "from pkg.left.x import X\n",
            "pkg/left/x.py": "import pkg\nfrom pkg import low\nX = low\n",
            "pkg/right.py": (
                "from typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n"
                "    from pkg.low import thing\n"
            ),
            "pkg/top.py": "from pkg.left import X\nfrom pkg import right\n\ndef f():\n    import pkg.low\n",
        },
    )
    assert check(pkg, "pkg", SYNTH_LAYERS, SYNTH_ROOTS) == []


def test_relative_imports_resolve(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a/__init__.py": "from . import b\nfrom .b import name\nfrom .. import c\n",
            "pkg/a/b.py": "from . import sibling\nfrom ..c import helper\nfrom .. import c, d\n",
            "pkg/a/sibling.py": "from . import not_a_module\nfrom .sub import leaf\n",
            "pkg/a/sub/__init__.py": "",
            "pkg/a/sub/leaf.py": "from ... import c\nfrom ...a import b\nfrom .. import *\n",
            "pkg/c.py": "",
            "pkg/d.py": "",
        },
    )
    graph = module_imports(pkg, "pkg")
    # In an __init__.py one dot is the package itself.
    assert targets(graph, "pkg.a") == ["pkg.a.b", "pkg.a.b", "pkg.c"]
    # In a plain module one dot is its parent package.
    assert targets(graph, "pkg.a.b") == ["pkg.a.sibling", "pkg.c", "pkg.c", "pkg.d"]
    # A name that is no submodule depends on the package that defines it.
    assert targets(graph, "pkg.a.sibling") == ["pkg.a", "pkg.a.sub.leaf"]
    assert targets(graph, "pkg.a.sub.leaf") == ["pkg.c", "pkg.a.b", "pkg.a"]
    assert [e.lineno for e in graph["pkg.a.b"]] == [1, 2, 3, 3]
    assert sorted(graph) == [
        "pkg",
        "pkg.a",
        "pkg.a.b",
        "pkg.a.sibling",
        "pkg.a.sub",
        "pkg.a.sub.leaf",
        "pkg.c",
        "pkg.d",
    ]


def test_imports_outside_the_package_are_ignored(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {"pkg/__init__.py": "", "pkg/a.py": "import os\nimport pkgextra.x\nfrom pkgextra import y\n"},
    )
    assert module_imports(pkg, "pkg")["pkg.a"] == []


def test_unassigned_module_is_reported(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/low.py": "",
            "pkg/lowest.py": "",  # matches no group: "pkg.low" is no prefix of "pkg.lowest"
        },
    )
    assert check(pkg, "pkg", SYNTH_LAYERS, SYNTH_ROOTS) == [
        "unassigned module: pkg.lowest is in no layer group and is not a root"
    ]


def test_root_that_imports_the_package_is_a_violation(tmp_path: Path) -> None:
    pkg = write_package(tmp_path, {"pkg/__init__.py": "from pkg.low import x\n", "pkg/low.py": "x = 1\n"})
    graph = module_imports(pkg, "pkg")
    assert layer_violations(graph, SYNTH_LAYERS, SYNTH_ROOTS) == [
        f"{pkg / '__init__.py'}:1: root imports the package: pkg -> pkg.low "
        "(root pkg must import nothing of the package)"
    ]


def test_longest_group_prefix_wins(tmp_path: Path) -> None:
    # pkg.left.deep sits in a higher tier than pkg.left, so it may import pkg.left but not back.
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/left/__init__.py": "",
            "pkg/left/x.py": "from pkg.left.deep import y\n",
            "pkg/left/deep/__init__.py": "",
            "pkg/left/deep/y.py": "from pkg.left import x\n",
        },
    )
    graph = module_imports(pkg, "pkg")
    layers = [["pkg.left"], ["pkg.left.deep"]]
    assert layer_violations(graph, layers, SYNTH_ROOTS) == [
        f"{pkg / 'left' / 'x.py'}:1: upward import: pkg.left.x -> pkg.left.deep.y "
        "(tier 0 pkg.left imports tier 1 pkg.left.deep)"
    ]


def test_dangling_import_is_reported(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/low.py": "def f():\n    from pkg.moved.away import thing\n",
            "pkg/top.py": "import pkg.gone\nfrom pkg.low import f\n",
        },
    )
    problems = check(pkg, "pkg", SYNTH_LAYERS, SYNTH_ROOTS)
    assert problems == [
        f"{pkg / 'low.py'}:2: dangling import: pkg.low -> pkg.moved.away (no such module in the package)",
        f"{pkg / 'top.py'}:1: dangling import: pkg.top -> pkg.gone (no such module in the package)",
    ]
