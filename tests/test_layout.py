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


#: package -> the packages of forklift_ftc its modules may not import (at module level or inside a
#: function), besides the core's rule (CORE, CORE_FILES: nothing of the paper or the forklift)
FORBIDDEN = {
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
    ("forklift_ftc.design.kalman", "run_kalman", "forklift_ftc.sim.diagnosers"),
    ("forklift_ftc.design.kalman", "KalmanRun", "forklift_ftc.sim.diagnosers"),
    ("forklift_ftc.design.kalman", "log_arrays", "forklift_ftc.sim.diagnosers"),
    ("forklift_ftc.design.decisions", "run_cusum", "forklift_ftc.sim.diagnosers"),
    ("forklift_ftc.design.decisions", "CusumRun", "forklift_ftc.sim.diagnosers"),
    ("forklift_ftc.design.parity", "run_parity", "forklift_ftc.sim.diagnosers"),
    ("forklift_ftc.design.parity", "ParityRun", "forklift_ftc.sim.diagnosers"),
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


def test_named_plants_and_the_default_log_scenario_are_registered_by_the_paper():
    """io/ names no plant: the scenario file's named plants and the scenario of a log diagnosed
    without one come from the registries the paper fills when it is imported."""
    from forklift_ftc.models.named import default_named_plant, named_plant, named_plants
    from forklift_ftc.paper import paper_plant, paper_uncertainty
    from forklift_ftc.sim.scenario import default_scenario

    assert named_plants()[:3] == ("paper", "paper-phys", "forklift")
    assert default_named_plant().name == "paper"
    assert named_plant("forklift").options_key == "forklift"
    assert named_plant("paper").uncertainty is paper_uncertainty
    assert default_scenario().name == "S1" and default_scenario().plant.name == paper_plant().name
    with pytest.raises(ff.UnknownNameError, match="no named plant 'moon'; registered: \\['paper'"):
        named_plant("moon")
