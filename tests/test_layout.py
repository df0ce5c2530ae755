"""Package layout: the generic core imports nothing of the paper or the forklift, design/ nothing of
the run time, the file formats or what is built on top, io/ nothing of the paper or the forklift;
old paths forward."""

from __future__ import annotations

import ast
import importlib
import pathlib
import warnings

import pytest

import forklift_ftc as ff

SRC = pathlib.Path(ff.__file__).parent
CORE = ["design", "sim", "runtime", "models", "reference"]
CORE_FILES = ["metrics.py", "faults.py", "realtime.py", "comparison.py", "errors.py", "_validate.py"]


#: package -> the packages of forklift_ftc its modules may not import (at module level or inside a function)
FORBIDDEN = {
    **{d: ("paper", "forklift") for d in CORE},
    "design": ("paper", "forklift", "io", "sim", "runtime", "campaign", "cli", "plots"),
    "io": ("paper", "forklift"),
}


def _package_imports(path: pathlib.Path, root: pathlib.Path = SRC) -> list[tuple[str, str]]:
    """``(written, target)`` per import of ``forklift_ftc`` in ``path`` (a file under ``root``), at
    module level or inside a function: ``target`` the imported module relative to the package
    ("design.observer", "sim", ...); ``from .. import io`` gives "io"."""
    here = path.relative_to(root).with_suffix("").parts      # ("design", "kalman")
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            written = "." * node.level + (node.module or "")
            if node.level:
                parts = list(here[:len(here) - node.level]) + (node.module.split(".") if node.module else [])
            elif node.module == "forklift_ftc" or (node.module or "").startswith("forklift_ftc."):
                parts = node.module.split(".")[1:]
            else:
                continue
            if parts:
                out.append((written, ".".join(parts)))
            else:                                              # from .. import io, sim
                out.extend((written, a.name) for a in node.names)
        elif isinstance(node, ast.Import):
            out.extend((a.name, a.name.split(".", 1)[1]) for a in node.names if a.name.startswith("forklift_ftc."))
    return out


def _violations(files, forbidden, root: pathlib.Path = SRC) -> list[str]:
    bad = []
    for f in files:
        for written, target in _package_imports(f, root):
            if target.split(".")[0] in forbidden:
                bad.append(f"{f.relative_to(root).as_posix()} imports {written}")
    return bad


def test_core_knows_nothing_of_the_paper_or_the_forklift():
    files = [f for d in CORE for f in (SRC / d).glob("*.py")] + [SRC / f for f in CORE_FILES]
    bad = _violations(files, ("paper", "forklift"))
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layers(package):
    """design/ is the design time: it imports nothing of the run time (runtime, sim), of the file
    formats (io) or of what is built on top (campaign, cli, plots, paper, forklift); io/ reads and
    writes files for the generic core and knows nothing of the paper or the forklift (their named
    plants and scenarios come from the registries they fill)."""
    files = sorted((SRC / package).glob("*.py"))
    assert files, package
    bad = _violations(files, FORBIDDEN[package])
    assert not bad, "\n".join(bad)


def test_the_layer_check_sees_relative_and_absolute_imports(tmp_path):
    """The check must be able to fail: relative, absolute and function-level imports of a
    forbidden package are caught, an import of an allowed one is not."""
    probe = tmp_path / "design" / "probe.py"
    probe.parent.mkdir()
    probe.write_text("from ..sim import scenario\nimport forklift_ftc.io.config\nfrom .observer import x\n"
                     "from .. import plots, models\ndef f():\n    from ..runtime.kalman import kalman_loop\n",
                     encoding="utf-8")
    assert _violations([probe], FORBIDDEN["design"], root=tmp_path) == [
        "design/probe.py imports ..sim", "design/probe.py imports forklift_ftc.io.config",
        "design/probe.py imports ..", "design/probe.py imports ..runtime.kalman"]
