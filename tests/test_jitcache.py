"""The numba cache cannot go stale: a kernel's cache entry depends on every numba source of the package."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import wm_bench.jitcache as jitcache

PACKAGE_DIR = Path(jitcache.__file__).resolve().parent


def _numba_modules() -> list[Path]:
    return [p for p in sorted(PACKAGE_DIR.rglob("*.py"))
            if p.name != "jitcache.py" and jitcache.is_numba_source(p.read_text())]


def test_every_numba_module_imports_the_cache_guard_before_its_first_kernel() -> None:
    mods = _numba_modules()
    assert len(mods) >= 15  # sim, planning/despot, models, data, the GAMMA predictor
    missing = []
    for p in mods:
        tree = ast.parse(p.read_text())
        guard = [n.lineno for n in tree.body if isinstance(n, ast.Import)
                 and any(a.name == "wm_bench.jitcache" for a in n.names)]
        first_kernel = min(d.lineno for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)
                           for d in n.decorator_list if "njit" in ast.unparse(d))
        if not guard or guard[0] > first_kernel:
            missing.append(str(p.relative_to(PACKAGE_DIR)))
    assert not missing, f"numba modules without `import wm_bench.jitcache` before their first @njit: {missing}"


def test_package_kernels_use_the_package_locator() -> None:
    from wm_bench.sim.control import wrap_angle

    locator = wrap_angle._cache._impl.locator
    assert type(locator).__name__.startswith("WMBench")
    assert locator.get_source_stamp()[1] == jitcache.sources_digest()


def test_digest_covers_every_layer() -> None:
    assert jitcache.sources_digest() == jitcache._digest(PACKAGE_DIR)
    names = {p.relative_to(PACKAGE_DIR).parts[0] for p in _numba_modules()}
    assert {"sim", "closedloop", "models", "data"} <= names


SCRIPT = """
import sys
from pathlib import Path
import wm_bench.jitcache as jc
pkg = Path(sys.argv[1])
if sys.argv[2] == "guarded":
    jc.PACKAGE_DIR = pkg.resolve()   # the synthetic package plays wm_bench
sys.path.insert(0, str(pkg.parent))
from kernels.outer import outer
print(outer())
"""


def _run(tmp: Path, mode: str) -> str:
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp / "kernels"), mode], capture_output=True,
                         text=True, timeout=300, cwd=tmp)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def _write(tmp: Path, value: int) -> None:
    pkg = tmp / "kernels"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "inner.py").write_text(textwrap.dedent(f"""
        from numba import njit

        @njit(cache=True)
        def inner():
            return {value}
        """))
    (pkg / "outer.py").write_text(textwrap.dedent("""
        from numba import njit
        from kernels.inner import inner

        @njit(cache=True)
        def outer():
            return inner() * 10
        """))


def test_an_edit_to_an_inlined_module_recompiles_its_callers(tmp_path: Path) -> None:
    guarded, plain = tmp_path / "guarded", tmp_path / "plain"
    for d in (guarded, plain):
        d.mkdir()
        _write(d, 1)
    assert _run(guarded, "guarded") == "10" and _run(plain, "plain") == "10"
    for d in (guarded, plain):
        _write(d, 2)  # only inner.py changes; outer.py, whose cache holds inner's old code, does not
    assert _run(plain, "plain") == "10"      # numba alone: the stale kernel (what the guard is for)
    assert _run(guarded, "guarded") == "20"  # with the package locator: recompiled
    assert not list((guarded / "kernels").rglob("*.tmp"))
