"""The model registry: shipped models declare what the study needs; plugins join through entry points."""
from __future__ import annotations

import sys
import textwrap
import warnings

import pytest

import usv_nmpc.models  # noqa: F401  (registers the shipped models)
from usv_nmpc.models import registry
from usv_nmpc.models.neural import NeuralPredictor

PLUGIN_MODULES = ("h1_fake_predictor", "h1_fake_module_plugin", "h1_fake_broken")

PREDICTOR_SRC = '''
import numpy as np
from usv_nmpc.models.base import Predictor
from usv_nmpc.models.registry import ModelInfo


class {cls}(Predictor):
    name = "{name}"
    info = ModelInfo(label="{label}", color="tab:olive", order={order})

    def fit(self, train, val=None, **kw):
        return self

    def predict(self, nu_hist, tau_hist, tau_future):
        return np.repeat(np.asarray(nu_hist)[:, -1:], np.shape(tau_future)[1], axis=1)

    def save(self, path):
        return path

    @classmethod
    def load(cls, path):
        return cls()

    def transition(self, horizon):
        raise NotImplementedError
'''


def fake_distribution(root, entry_points: str, name: str = "h1-fake-plugin") -> None:
    """An installed distribution as importlib.metadata finds it: <name>.dist-info on a sys.path entry."""
    info = root / f"{name.replace('-', '_')}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))


@pytest.fixture
def plugin_path(tmp_path, monkeypatch):
    """A tmp sys.path entry; afterwards the registry holds exactly what it held before."""
    before = registry.available_models()
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    monkeypatch.undo()  # sys.path without tmp_path
    for name in set(registry.available_models()) - set(before):
        registry.unregister(name)
    for mod in PLUGIN_MODULES:
        sys.modules.pop(mod, None)
    registry.load_plugins(reload=True)  # rescan the real environment
    assert registry.available_models() == before


def test_shipped_models_declare_what_the_study_reads():
    names = registry.available_models()
    assert names[:4] == ["seq2seq", "gru", "msmlp", "fossen"]  # table order (ModelInfo.order)
    assert registry.network_models() == ["seq2seq", "gru", "msmlp"]
    colours = [registry.color(n) for n in names]
    assert len(set(colours)) == len(colours)  # one colour per model in every figure
    labels = [registry.label(n) for n in names]
    assert len(set(labels)) == len(labels) and registry.label("gru noisy") == "Seq2Seq GRU noisy"
    for name in registry.network_models():
        cls, info = registry.predictor_class(name), registry.model_info(name)
        assert issubclass(cls, NeuralPredictor)
        assert info.default_epochs == cls.config_cls().epochs
        defaults = {k: getattr(cls.config_cls(), k) for k in info.architecture}
        assert defaults == dict(info.architecture)  # the selected architecture is the default config
        assert cls.schedule_for(info.default_epochs)["lr_step_epochs"] == cls.config_cls().lr_step_epochs
        # the training-cost estimate grows with epochs and horizon (it orders jobs and weighs bars)
        t = cls.estimate_train_seconds(horizon=20, layers=1, width=32, epochs=100)
        assert 0 < cls.estimate_train_seconds(horizon=5, layers=1, width=32, epochs=100) < t
        assert cls.estimate_train_seconds(horizon=20, layers=1, width=32, epochs=200) == pytest.approx(2 * t)


def test_unknown_model_names_the_available_ones():
    with pytest.raises(ValueError, match="unknown model 'lstm2'; available: seq2seq, gru, msmlp, fossen"):
        registry.predictor_class("lstm2")


def test_a_name_is_taken_once():
    cls = registry.predictor_class("gru")
    impostor = type("Seq2SeqGRU", (cls,), {"__module__": "someone_else"})
    with pytest.raises(ValueError, match="'gru' .* already taken by usv_nmpc.models.gru.Seq2SeqGRU"):
        registry.register(impostor)
    assert registry.predictor_class("gru") is cls


def test_an_installed_plugin_appears_in_the_model_list(plugin_path):
    (plugin_path / "h1_fake_predictor.py").write_text(
        PREDICTOR_SRC.format(cls="Persistence", name="h1persist", label="Persistence", order=25))
    (plugin_path / "h1_fake_module_plugin.py").write_text(  # a module whose import registers its class
        "from usv_nmpc.models.registry import register\n"
        + PREDICTOR_SRC.format(cls="Other", name="h1other", label="Other", order=200).replace(
            "class Other(", "@register\nclass Other("))
    fake_distribution(plugin_path, """
        [usv_nmpc.predictors]
        h1persist = h1_fake_predictor:Persistence
        h1other = h1_fake_module_plugin
        """)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a good plugin loads silently
        registry.load_plugins(reload=True)
    names = registry.available_models()
    assert names.index("msmlp") < names.index("h1persist") < names.index("fossen")  # its order 25
    assert registry.competitor_models()[-1] == "h1other"  # the reference models sort after it (order 1000)
    assert registry.label("h1persist noisy") == "Persistence noisy" and registry.color("h1persist") == "tab:olive"
    assert "h1persist" not in registry.network_models()


def test_a_broken_plugin_warns_and_the_others_still_load(plugin_path):
    (plugin_path / "h1_fake_broken.py").write_text("raise ImportError('needs a package that is not installed')\n")
    (plugin_path / "h1_fake_predictor.py").write_text(
        PREDICTOR_SRC.format(cls="Persistence", name="h1persist", label="Persistence", order=25)
        + "\n\nclass NoInfo(Persistence):\n    name = 'h1noinfo'\n    info = None\n"
        + "\n\nclass Squatter(Persistence):\n    name = 'seq2seq'\n")
    fake_distribution(plugin_path, """
        [usv_nmpc.predictors]
        broken = h1_fake_broken:Model
        noinfo = h1_fake_predictor:NoInfo
        squatter = h1_fake_predictor:Squatter
        h1persist = h1_fake_predictor:Persistence
        """)
    shipped = registry.predictor_class("seq2seq")
    with pytest.warns(UserWarning) as caught:
        registry.load_plugins(reload=True)
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 3
    assert "predictor plugin 'broken' (h1_fake_broken:Model) failed to load: ImportError: needs a package" \
        in messages[0]
    assert "'noinfo'" in messages[1] and "info = ModelInfo" in messages[1]
    assert "'squatter'" in messages[2] and "already taken" in messages[2]
    assert "h1persist" in registry.available_models()
    assert registry.predictor_class("seq2seq") is shipped and "h1noinfo" not in registry.available_models()
