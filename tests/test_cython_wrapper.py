"""The Cython wrapper is compiled once per machine and renamed for every later solver
(control/cython_wrapper.py): the renamed object is the one gcc makes, byte for byte, and a solver
wrapped so flies as one whose wrapper was compiled; a stored object that does not fit is not used."""
from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from usv_nmpc.control import acados_env
from usv_nmpc.control.controller import RtiController
from usv_nmpc.control.cython_wrapper import FOLDER, OBJECT
from usv_nmpc.control.options import VelocityOcpOptions
from usv_nmpc.models.fossen import FossenModel

pytestmark = pytest.mark.skipif(not (shutil.which("objcopy") and shutil.which("nm")), reason="needs binutils")


def _thrusts(ctrl, n: int = 15) -> np.ndarray:
    ref = np.tile([0.8, 0.0, 0.2], (ctrl.horizon + 1, 1))
    return np.array([ctrl(np.array([0.3 + 0.02 * k, 0.0, 0.05]), ref) for k in range(n)])


def _meta(ctrl) -> dict:
    return json.loads((ctrl.ocp.handle.directory / "meta.json").read_text())


@pytest.mark.slow
def test_a_renamed_wrapper_is_the_object_gcc_makes_and_one_that_does_not_fit_is_compiled(tmp_path, monkeypatch):
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "cache"))
    model = FossenModel.thesis()
    first = RtiController(model, VelocityOcpOptions(horizon=3))
    second = RtiController(model, VelocityOcpOptions(horizon=4))  # another solver: another model name
    assert first.ocp.handle.built and second.ocp.handle.built
    assert _meta(first)["cython_wrapper"] == "compiled" and _meta(second)["cython_wrapper"] == "renamed"
    assert second.ocp.handle.cython

    # gcc compiles the second solver's wrapper in a copy of its folder: the same bytes as the renamed one
    real = second.ocp.handle.directory
    copy = tmp_path / "copy"
    shutil.copytree(real, copy, symlinks=True)
    (copy / OBJECT).unlink()
    make = subprocess.run(["make", "ocp_cython_o"], cwd=copy, env=acados_env._build_env(acados_env.check_toolchain()),
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stdout[-2000:] + make.stderr[-2000:]
    assert (copy / OBJECT).read_bytes() == (real / OBJECT).read_bytes()

    # a kept object that does not fit (one symbol would keep the placeholder's name) is compiled instead;
    # that solver flies as the renamed one
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "other"))
    (kept,) = (tmp_path / "cache" / FOLDER).iterdir()
    shutil.copytree(kept, tmp_path / "other" / FOLDER / kept.name)
    bad = tmp_path / "other" / FOLDER / kept.name / "symbols.json"
    bad.write_text(json.dumps(json.loads(bad.read_text())[:-1]))
    compiled = RtiController(model, VelocityOcpOptions(horizon=4))
    assert _meta(compiled)["cython_wrapper"] == "compiled" and compiled.ocp.handle.cython
    assert np.array_equal(_thrusts(second), _thrusts(compiled))
