"""A stage's solvers compiled ahead on a pool (experiments/prebuild.py): each missing solver once, the
flights then build nothing, and a stage whose solvers are all cached starts no pool."""
from __future__ import annotations

import pytest

from usv_nmpc.control import acados_env
from usv_nmpc.experiments import builds, prebuild
from usv_nmpc.models.fossen import FossenModel


@pytest.mark.slow
def test_missing_solvers_compile_on_the_pool_and_the_flights_then_build_none(tmp_path, monkeypatch):
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "cache"))
    model = FossenModel.thesis()
    folder = model.save(tmp_path / "fossen")
    entries = [{"model_dir": folder, "horizon": H, "solver": "nmpc"} for H in (3, 4, 4)]  # H = 4 twice: one key
    assert [e["horizon"] for e in prebuild.missing(entries)] == [3, 4]
    mark = builds.mark()
    assert prebuild.prebuild(entries, workers=2, progress=False) == 2
    done = builds.since(mark)
    assert len(done) == 2 and len({r["key"] for r in done}) == 2  # compiled in the workers, counted here
    own = len(acados_env.BUILDS)
    for H in (3, 4):
        assert not prebuild.velocity_controller(model, H).ocp.handle.built  # the flight loads it
    assert len(acados_env.BUILDS) == own
    assert prebuild.missing(entries) == []
    assert prebuild.prebuild(entries, workers=2, progress=False) == 0  # all cached: no pool


@pytest.mark.parametrize("solver", [prebuild.NMPC, prebuild.PEER, prebuild.POSITION, prebuild.POSITION_PEER])
def test_cached_only_raises_for_a_missing_solver_and_builds_nothing(solver, tmp_path, monkeypatch):
    """Ours and the plain-acados peers' builders, velocity and position, refuse to compile inside cached_only()."""
    from usv_nmpc.control.missions import get_mission
    from usv_nmpc.experiments.peers.timing import mission_weights

    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "cache"))
    own = len(acados_env.BUILDS)
    entry = {"horizon": 3, "solver": solver, "weights": mission_weights(get_mission("star"))}
    with pytest.raises(acados_env.NotCached), acados_env.cached_only():
        prebuild._construct(FossenModel.thesis(), entry)
    assert len(acados_env.BUILDS) == own and not acados_env._CACHED_ONLY
    assert not (tmp_path / "cache" / "solvers").exists() or not list((tmp_path / "cache" / "solvers").glob("[0-9a-f]*"))
