"""Package layout: the generic core imports nothing of the paper or the forklift; old paths forward."""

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


def _imports(path: pathlib.Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            out.append("." * node.level + (node.module or ""))
        elif isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
    return out


def test_core_knows_nothing_of_the_paper_or_the_forklift():
    files = [f for d in CORE for f in (SRC / d).glob("*.py")] + [SRC / f for f in CORE_FILES]
    bad = []
    for f in files:
        for mod in _imports(f):
            name = mod.lstrip(".")
            if name.split(".")[0] in ("paper", "forklift") or name.startswith(("forklift_ftc.paper", "forklift_ftc.forklift")):
                bad.append(f"{f.relative_to(SRC)} imports {mod}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("old, name, new", [
    ("forklift_ftc", "paper_plant", "forklift_ftc.paper"),
    ("forklift_ftc", "forklift_params", "forklift_ftc.forklift"),
    ("forklift_ftc.models", "ForkliftParams", "forklift_ftc.forklift"),
    ("forklift_ftc.models.forklift", "PAPER_A", "forklift_ftc.paper.plant"),
    ("forklift_ftc.models.family", "family_plant", "forklift_ftc.forklift.family"),
    ("forklift_ftc.design.schedule", "design_schedule", "forklift_ftc.forklift.schedule"),
    ("forklift_ftc.experiment", "reproduce", "forklift_ftc.paper.reproduce"),
    ("forklift_ftc.scheduling_experiment", "compare_fixed_vs_scheduled", "forklift_ftc.paper.scheduling"),
    ("forklift_ftc.sim", "paper_scenario", "forklift_ftc.paper"),
    ("forklift_ftc.sim.scenario", "PAPER_SCENARIOS", "forklift_ftc.paper.scenarios"),
    ("forklift_ftc.sim.banks", "isolation_study", "forklift_ftc.paper.isolation"),
])
def test_old_paths_forward_with_a_deprecation_warning(old, name, new):
    with pytest.warns(DeprecationWarning, match=f"{name} moved to {new}"):
        value = getattr(importlib.import_module(old), name)
    assert value is getattr(importlib.import_module(new), name)


def test_unknown_names_still_raise():
    with pytest.raises(AttributeError):
        ff.no_such_name  # noqa: B018
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(AttributeError):
            importlib.import_module("forklift_ftc.models").no_such_name  # noqa: B018


def test_design_presets_are_registered_by_the_packages_on_top():
    """The core holds no plant's tuned values: the forklift registers its preset itself."""
    from forklift_ftc.design import defaults
    from forklift_ftc.forklift import model

    src = (SRC / "design" / "defaults.py").read_text(encoding="utf-8")
    assert "-13.0" not in src and "-25.0" not in src          # the forklift's poles are not in the core
    assert defaults.DESIGN_PRESETS["forklift"]["observer"]["poles"] == model.DEFAULT_OBSERVER_POLES
    with pytest.raises(ff.ParameterError, match="not preset options"):
        defaults.register_design_preset("x", observer={"delta": 0.1}, controller={})
