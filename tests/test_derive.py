"""ehopt derive: text, LaTeX and C exports of the derived law; the C compiles and agrees."""

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from ehopt.cli import main
from ehopt.derive import derive, export_derivation
from ehopt.params import PlantParams


@pytest.fixture(scope="module", params=["rbfsmeso", "rbfsmeso-corrected", "pid"])
def derivation(request):
    return derive(request.param)


def test_text_export_names_every_quantity(derivation):
    text = export_derivation(derivation, "text")["text"]
    assert "u = min(max(" in text and "## Closed-loop right-hand side" in text
    if derivation.controller.name != "pid":
        for needle in ("alpha = ", "alpha_dot = ", "s2 = ", "w_f2_0_dot = ", "w_g_0_dot = ",
                       "d1_hat_dot = ", "x1d_3"):
            assert needle in text, needle


def test_latex_export_is_a_document(derivation, tmp_path):
    files = export_derivation(derivation, "latex", tmp_path)["files"]
    tex = files[0].read_text()
    assert tex.startswith("\\documentclass") and tex.rstrip().endswith("\\end{document}")
    assert tex.count("\\begin{align*}") == tex.count("\\end{align*}") >= 2
    assert tex.count("{") == tex.count("}")
    if derivation.controller.name != "pid":
        assert "\\dot\\alpha &=" in tex and "\\arctan" in tex


def _inputs(f, rng, d):
    plant = PlantParams()
    gains = d.controller.default_gains()
    pm = 0.5 * (plant.supply_pressure + plant.return_pressure)
    values = {
        "t": [rng.uniform(0, 20)], "dt": [1e-4],
        "x": [rng.uniform(-0.01, 0.01), rng.uniform(-0.05, 0.05), pm + rng.uniform(-4e6, 4e6),
              pm + rng.uniform(-4e6, 4e6)],
        "r": [rng.uniform(-0.015, 0.015), rng.uniform(-0.09, 0.09), rng.uniform(-0.6, 0.6),
              rng.uniform(-4, 4), rng.uniform(-25, 25)],
        "nominal": list(plant.to_vector()), "gains": list(gains.to_vector()),
    }
    n_xc = f.nnz_in(f.index_in("xc"))
    xc = rng.normal(size=n_xc) * 1e-3
    if n_xc > 3:
        xc[3:] = rng.normal(size=n_xc - 3) * 1e5
    values["xc"] = list(xc)
    return [values[f.name_in(i)] for i in range(f.n_in())]


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="needs a C compiler")
def test_generated_c_compiles_and_matches_python(derivation, tmp_path):
    files = export_derivation(derivation, "c", tmp_path)["files"]
    source, header = files
    assert header.read_text().count(f"{derivation.name}_law") >= 1
    lib = tmp_path / "libctrl.so"
    cc = shutil.which("cc") or shutil.which("gcc")
    subprocess.run([cc, "-O2", "-Wall", "-fPIC", "-shared", str(source), "-o", str(lib), "-lm"],
                   check=True, capture_output=True, text=True)
    rng = np.random.default_rng(3)
    for py in (derivation.law_function(), derivation.step_function()):
        c_fun = ca.external(py.name(), str(lib))
        for _ in range(20):
            args = _inputs(py, rng, derivation)
            for a, b in zip(py(*args), c_fun(*args)):
                np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-300)


def test_step_function_is_euler_on_controller_states(derivation):
    law, step = derivation.law_function(), derivation.step_function()
    rng = np.random.default_rng(4)
    args = _inputs(step, rng, derivation)
    dt, rest = args[0], args[1:]
    u, xc_next = step(*args)
    outs = law(*rest)
    np.testing.assert_allclose(np.asarray(u), np.asarray(outs[0]))
    xc = np.asarray(rest[2], dtype=float).reshape(-1, 1)
    np.testing.assert_allclose(np.asarray(xc_next), xc + dt[0] * np.asarray(outs[1]), rtol=1e-12)


def test_cli_derive_prints_and_writes(capsys, tmp_path):
    assert main(["derive", "--controller", "rbfsmeso", "--format", "text"]) == 0
    out = capsys.readouterr().out
    assert "alpha_dot = " in out
    assert main(["derive", "--controller", "rbfsmeso-corrected", "--format", "c", "--out",
                 str(tmp_path)]) == 0
    assert (tmp_path / "rbfsmeso_corrected_controller.c").exists()
    assert (tmp_path / "rbfsmeso_corrected_controller.h").exists()
