"""Signal names in the generated C (codegen): any name a plant accepts gives C that compiles with
-Werror (names in comments and in main.c's header literal escaped); a name that would corrupt the
CSV header main.c prints is refused with a one-line error naming it."""

from __future__ import annotations

import shutil
import subprocess

import pytest

import forklift_ftc as ff
from forklift_ftc import codegen
from forklift_ftc.errors import ParameterError
from forklift_ftc.runtime.print_c import c_comment, c_string

from tests.helpers import assert_one_line_error, run_cli, write_toml

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                              reason="no C compiler on this machine")

#: names that end a comment, open one, form trigraphs, hold a printf conversion, a backslash, UTF-8
ODD_SENSORS = ("cur*/rent", "a/*b\\", "100% \u00fc ??= {x}")
ODD_INPUT = "volt??/age"


def _plant(sensors=ODD_SENSORS, inputs=(ODD_INPUT,)):
    return ff.LinearPlant(A=[[-10.0, 1.0], [-0.02, -2.0]], B=[[0.0], [2.0]],
                          C=[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], sensor_names=sensors, input_names=inputs)


def test_c_comment_and_c_string_escape_what_c_would_read():
    for text in ("*/", "/*", "*/*", "a/*b*/c", "??/", "??=", "x\ny\tz\x1b\u2028"):
        out = c_comment(text)
        assert "*/" not in out and "/*" not in out and "\n" not in out and "??" + "/" not in out, out
        assert "??=" not in out and out.isprintable()
    assert c_comment("plain text (1/2) * 3, a_b") == "plain text (1/2) * 3, a_b"     # safe text as it is
    assert c_string('a"b\\c?%\n') == '"a\\"b\\\\c\\?%\\n"'
    assert c_string("\u00fc") == '"\\303\\274"'                                      # its UTF-8 bytes


@needs_cc
def test_odd_names_give_c_that_compiles_and_prints_them(tmp_path):
    """Names with ``*/``, ``/*``, trigraphs, ``%``, a backslash and UTF-8: the project builds with
    -Werror and ftc_main's header line holds the names as given; the step's C is the same as for
    plain names (the names reach comments and the header only)."""
    obs = ff.design_observer(_plant(), [ODD_SENSORS[0], ODD_SENSORS[2]], dt=1e-3)
    proj = codegen.generate_c(obs, None, reference_source="input", description="plant we*/ird??/.toml")
    d = proj.write(tmp_path / "odd")
    exe = codegen.build(d, target="ftc_main")
    codegen.build(d)
    r = subprocess.run([str(exe)], input=b"t,a,b,c,u\n0,1,2,3,4\n", capture_output=True, check=True)
    header = r.stdout.decode("utf-8").splitlines()[0]
    mon = (ODD_SENSORS[0], ODD_SENSORS[2])
    assert header.split(",") == (["t", f"u_{ODD_INPUT}"] + [f"fhat_{s}" for s in mon] + [f"J_{s}" for s in mon]
                                 + [f"flag_{s}" for s in mon])
    plain = ff.design_observer(_plant(("s1", "s2", "s3"), ("u1",)), ["s1", "s3"], dt=1e-3)
    ref = codegen.generate_c(plain, None, reference_source="input", description="plant we*/ird??/.toml")
    strip = lambda text: text.split("*/", 1)[1]      # noqa: E731 (the files past their comment header)
    assert strip(proj.files["ftc.c"]) == strip(ref.files["ftc.c"])
    assert strip(proj.files["ftc.h"]) == strip(ref.files["ftc.h"])


@pytest.mark.parametrize("sensors, inputs, bad", [
    (('sp"eed', "cur*/rent", "sum\n"), ("u",), r"""^sensor names must hold no comma, .* got 'sp"eed', 'sum\\n' """),
    (("a,b", "c", "d"), ("u",), r"^sensor names must hold no comma, .* got 'a,b' "),
    (("a", "b", "c"), ("u\t1",), r"^input names must hold no comma, .* got 'u\\t1' "),
])
def test_names_that_corrupt_the_csv_header_are_refused(tmp_path, sensors, inputs, bad):
    obs = ff.design_observer(_plant(sensors, inputs), [0], dt=1e-3)
    with pytest.raises(ParameterError, match=bad):
        codegen.generate_c(obs, None, reference_source="input")


def test_cli_codegen_refuses_a_header_corrupting_name_and_writes_nothing(tmp_path):
    plant = write_toml(tmp_path, 'A = [[-10.0, 1.0], [-0.02, -2.0]]\nB = [[0.0], [2.0]]\n'
                                 'C = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]\ninput_names = ["voltage"]\n'
                                 'sensor_names = ["sp\\"eed", "cur*/rent", "sum\\n"]\nmonitored = ["sp\\"eed"]\n', "p.toml")
    r = run_cli(["codegen", "--plant", plant, "--out", tmp_path / "c"])
    assert_one_line_error(*r, r"""sensor names must hold no comma, double quote or control character .* """
                              r"""got 'sp"eed', 'sum\\n'""", "codegen")
    assert not (tmp_path / "c").exists()
