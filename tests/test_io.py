"""Files a user hands us that are not JSON: each reader names the file, and nothing is half-loaded."""
import numpy as np
import pytest

from usv_nmpc.data.dataset import Dataset, DatasetError, read_dataset, sidecar_path, write_dataset
from usv_nmpc.models import load_predictor
from usv_nmpc.models.fossen import FossenModel
from usv_nmpc.utils.io import read_json

BROKEN = '{"model": "fossen", '  # cut off mid-write


def test_read_json_names_the_file_and_what_it_should_hold(tmp_path):
    f = tmp_path / "thing.json"
    f.write_text(BROKEN)
    with pytest.raises(KeyError, match=r"thing\.json: not valid JSON, expected a widget"):
        read_json(f, "a widget", KeyError)
    f.write_bytes(b"\xff\xfe\x00")  # not text at all
    with pytest.raises(ValueError, match=r"thing\.json: not valid JSON"):
        read_json(f)
    f.write_text('{"a": [1, 2]}')
    assert read_json(f) == {"a": [1, 2]}


def test_model_mission_dataset_and_results_readers_refuse_broken_json(tmp_path):
    from usv_nmpc.control.missions import load_mission
    from usv_nmpc.experiments.reproduce import rebuild_report

    folder = FossenModel.thesis().save(tmp_path / "m")
    (folder / "model.json").write_text(BROKEN)
    with pytest.raises(ValueError, match=r"model\.json: not valid JSON, expected model metadata"):
        load_predictor(folder)
    with pytest.raises(ValueError, match=r"model\.json: not valid JSON"):
        FossenModel.load(folder)

    mission = tmp_path / "mine.json"
    mission.write_text("waypoints: [[0, 0]]")  # YAML, not JSON
    with pytest.raises(ValueError, match=r"mine\.json: not valid JSON, expected a mission"):
        load_mission(mission)

    t = np.arange(50) * 0.1
    ds = Dataset(t=t, tau=np.zeros((50, 2)), nu=np.zeros((50, 3)), eta=np.zeros((50, 3)))
    csv = write_dataset(tmp_path / "d.csv", ds)
    sidecar_path(csv).write_text(BROKEN)
    with pytest.raises(DatasetError, match=r"not valid JSON, expected the dataset's sidecar"):
        read_dataset(csv)

    out = tmp_path / "results"
    out.mkdir()
    (out / "results.json").write_text(BROKEN)
    with pytest.raises(ValueError, match=r"results\.json: not valid JSON"):
        rebuild_report(out)
