"""MS-MLP and Seq2Seq (LSTM and GRU cells): training, float64 CasADi export equal to torch, artifacts
that refuse bad folders."""
from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ca = pytest.importorskip("casadi")

from usv_nmpc.config import TAU_MAX, TAU_MIN, THESIS_FOSSEN_PARAMS as P, TS  # noqa: E402
from usv_nmpc.data.dataset import Dataset  # noqa: E402
from usv_nmpc.data.windows import make_windows  # noqa: E402
from usv_nmpc.models import available_models, load_predictor  # noqa: E402
from usv_nmpc.models.gru import GRUConfig, Seq2SeqGRU  # noqa: E402
from usv_nmpc.models.msmlp import MSMLP, MSMLPConfig  # noqa: E402
from usv_nmpc.models.neural import WEIGHTS_FILE, ArtifactError  # noqa: E402
from usv_nmpc.models.seq2seq import Seq2Seq, Seq2SeqConfig  # noqa: E402

H = 6  # short horizon keeps the tests fast


def fossen_record(n: int, seed: int, hold: int = 8) -> Dataset:
    """The discrete Fossen model (eq. 3.1, Table 4.2) under piecewise-constant random thrusts."""
    rng = np.random.default_rng(seed)
    tau = np.repeat(rng.uniform(TAU_MIN, TAU_MAX, size=(n // hold + 1, 2)), hold, axis=0)[:n]
    nu = np.zeros((n, 3))
    for k in range(n - 1):
        u, v, r = nu[k]
        f1, f2 = tau[k]
        nu[k + 1] = [
            P["alpha1"] * u + P["alpha2"] * abs(u) * u + P["alpha3"] * v * r + P["alpha4"] * r * r
            + P["alpha5"] * (f1 + f2),
            P["beta1"] * v + P["beta2"] * abs(v) * v + P["beta3"] * u * r,
            P["gamma1"] * r + P["gamma2"] * abs(r) * r + P["gamma3"] * u * v + P["gamma4"] * u * r
            + P["gamma5"] * (f1 - f2),
        ]
    return Dataset(t=np.arange(n) * TS, tau=tau, nu=nu, eta=np.zeros((n, 3)), meta={"seed": seed})


@pytest.fixture(scope="module")
def data():
    return fossen_record(400, seed=1), fossen_record(200, seed=2)


def small_mlp(**kw):
    base = dict(horizon=H, layers=2, width=16, epochs=40, batch_size=64, torch_threads=1)
    return MSMLP(**{**base, **kw})


def small_s2s(cls=Seq2Seq, **kw):
    base = dict(horizon=H, layers=1, width=8, head_hidden=8, epochs=15, batch_size=64, torch_threads=1)
    return cls(**{**base, **kw})


@pytest.fixture(scope="module")
def mlp(data):
    return small_mlp().fit(*data, progress=False)


@pytest.fixture(scope="module")
def s2s(data):
    return small_s2s().fit(*data, progress=False)


@pytest.fixture(scope="module")
def s2s_deep(data):  # two layers: h and c stack both
    return small_s2s(layers=2, epochs=3).fit(*data, progress=False)


@pytest.fixture(scope="module")
def gru(data):
    return small_s2s(Seq2SeqGRU).fit(*data, progress=False)


@pytest.fixture(scope="module")
def gru_deep(data):
    return small_s2s(Seq2SeqGRU, layers=2, epochs=3).fit(*data, progress=False)


ENCODER_DECODERS = ["s2s", "s2s_deep", "gru", "gru_deep"]


def random_inputs(model, b, h, seed=0):
    rng = np.random.default_rng(seed)
    nu_lo, nu_hi = np.array([-1.5, -1.2, -1.3]), np.array([2.4, 1.2, 1.3])
    nu_hist = rng.uniform(nu_lo, nu_hi, size=(b, model.vel_history, 3))
    tau_hist = rng.uniform(TAU_MIN, TAU_MAX, size=(b, model.thrust_history, 2))
    tau_future = rng.uniform(TAU_MIN, TAU_MAX, size=(b, h, 2))
    return nu_hist, tau_hist, tau_future


def val_windows(model, ds, h=H):
    return make_windows(ds.nu, ds.tau, model.vel_history, model.thrust_history, h)


def test_networks_registered_in_table_order():
    names = available_models()
    assert {"msmlp", "seq2seq", "gru"} <= set(names)
    assert names.index("seq2seq") < names.index("gru") < names.index("msmlp")


def test_thesis_defaults():
    m, s = MSMLPConfig(), Seq2SeqConfig()
    assert (m.horizon, m.layers, m.width, m.vel_history, m.thrust_history) == (20, 2, 64, 5, 4)
    assert (m.epochs, m.batch_size, m.lr, m.lr_step_epochs, m.lr_gamma) == (1000, 1024, 1e-2, 100, 0.5)
    assert (s.horizon, s.layers, s.width, s.head_hidden, s.history) == (20, 1, 32, 32, 5)
    assert (s.epochs, s.batch_size, s.lr) == (2000, 512, 5e-2)
    assert Seq2Seq().vel_history == Seq2Seq().thrust_history == 5
    assert GRUConfig() == GRUConfig(**vars(s))  # the GRU has the LSTM's sizes and training set-up
    assert Seq2SeqGRU().architecture() == {**Seq2Seq().architecture(), "type": "gru", "cell": "gru"}


def test_schedule_is_compressed_to_the_epochs():
    assert MSMLP.schedule_for(1000) == {"epochs": 1000, "lr_step_epochs": 100}
    assert Seq2Seq.schedule_for(500) == {"epochs": 500, "lr_step_epochs": 50}
    assert Seq2SeqGRU.schedule_for(500) == Seq2Seq.schedule_for(500)
    assert MSMLP.schedule_for(20)["lr_step_epochs"] == 10  # short runs keep a halving period of 10
    assert MSMLP.schedule_for(None) == {}


@pytest.mark.parametrize("bad", [dict(width=0), dict(layers=-1), dict(lr=0.0), dict(noise_std=-0.1),
                                 dict(horizon=2.5), dict(torch_threads=0)])
def test_bad_config_is_rejected(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        MSMLPConfig(**bad)
    with pytest.raises(ValueError, match=next(iter(bad))):
        Seq2SeqConfig(**bad)
    with pytest.raises(ValueError, match=next(iter(bad))):
        GRUConfig(**bad)


# --------------------------------------------------------------------------- training

@pytest.mark.parametrize("fixture", ["mlp", "s2s", "gru"])
def test_training_learns_the_toy_system(fixture, data, request):
    model = request.getfixturevalue(fixture)
    assert model.training["best_val_loss"] < 0.2 * model.training["initial_val_loss"]
    w = val_windows(model, data[1])
    pred = model.predict(w.nu_hist, w.tau_hist, w.tau_future)
    assert pred.shape == w.target.shape and pred.dtype == np.float64
    mse = ((pred - w.target) ** 2).sum(-1).mean()
    hold = ((w.nu_hist[:, -1:, :] - w.target) ** 2).sum(-1).mean()  # "velocity stays nu_k"
    assert mse < 0.5 * hold


def test_best_checkpoint_is_kept(mlp):
    hist = np.array(mlp.history)
    best = int(np.argmin(hist[:, 2]))
    assert mlp.training["best_epoch"] == int(hist[best, 0])
    assert mlp.training["best_val_loss"] == pytest.approx(hist[best, 2])


def test_same_seed_same_weights_other_seed_differs(data):
    a = small_mlp(epochs=3).fit(*data, progress=False)
    b = small_mlp(epochs=3).fit(*data, progress=False)
    c = small_mlp(epochs=3, seed=1).fit(*data, progress=False)
    for k, v in a.net.state_dict().items():
        assert torch.equal(v, b.net.state_dict()[k]), k
    assert not all(torch.equal(v, c.net.state_dict()[k]) for k, v in a.net.state_dict().items())
    assert a.artifact_hash() == b.artifact_hash() != c.artifact_hash()
    for cls in (Seq2Seq, Seq2SeqGRU):
        s1 = small_s2s(cls, epochs=2).fit(*data, progress=False)
        s2 = small_s2s(cls, epochs=2).fit(*data, progress=False)
        assert s1.artifact_hash() == s2.artifact_hash()
    assert s1.artifact_hash() != small_s2s(epochs=2).fit(*data, progress=False).artifact_hash()  # GRU != LSTM


def test_noise_training_is_seeded_and_changes_the_fit(data):
    clean = small_mlp(epochs=2).fit(*data, progress=False)
    noisy1 = small_mlp(epochs=2, noise_std=0.1).fit(*data, progress=False)
    noisy2 = small_mlp(epochs=2, noise_std=0.1).fit(*data, progress=False)
    assert noisy1.artifact_hash() == noisy2.artifact_hash() != clean.artifact_hash()


def test_holdout_without_validation_set(data):
    m = small_mlp(epochs=1).fit(data[0], progress=False)
    assert m.training["validation"].startswith("holdout")
    assert m.val_hash is None
    n_tr, n_va = m.training["n_train_windows"], m.training["n_val_windows"]
    assert 0.1 < n_va / (n_tr + n_va) < 0.3


def test_callback_sees_every_epoch_and_can_stop(data):
    seen = []

    def cb(epoch, train_loss, val_loss):
        seen.append((epoch, train_loss, val_loss))
        return epoch == 3

    m = small_mlp(epochs=10).fit(*data, progress=False, callback=cb)
    assert [e for e, _, _ in seen] == [1, 2, 3]
    assert m.training["epochs_run"] == 3
    assert all(np.isfinite(t) and np.isfinite(v) for _, t, v in seen)


def test_threads_are_restored(data):
    before = torch.get_num_threads()
    small_mlp(epochs=1, torch_threads=1).fit(*data, progress=False)
    assert torch.get_num_threads() == before


# --------------------------------------------------------------------------- predict and horizons

def test_msmlp_horizon_is_fixed(mlp):
    with pytest.raises(ValueError, match="trained for H = 6"):
        mlp.predict(*random_inputs(mlp, 2, H + 1))
    with pytest.raises(ValueError, match="trained for H = 6"):
        mlp.transition(H + 1)


def test_predict_rejects_bad_shapes(mlp):
    nu_hist, tau_hist, tau_future = random_inputs(mlp, 2, H)
    with pytest.raises(ValueError, match="velocity samples"):
        mlp.predict(nu_hist[:, :2], tau_hist, tau_future)
    with pytest.raises(ValueError, match="tau_future"):
        mlp.predict(nu_hist, tau_hist, tau_future[..., :1])
    with pytest.raises(ValueError, match="batch sizes"):
        mlp.predict(nu_hist, tau_hist[:1], tau_future)


def test_untrained_model_says_so():
    with pytest.raises(RuntimeError, match="not trained"):
        MSMLP().predict(*random_inputs(MSMLP(), 1, 20))


# --------------------------------------------------------------------------- CasADi export

def test_msmlp_casadi_equals_torch_float64(mlp):
    f = mlp.casadi_function()
    assert isinstance(f, ca.Function) and f.name() == "f_mlp_vel"
    assert f.size1_in(0) == 15 and f.size1_in(1) == 8 and f.size1_in(2) == 2 * H and f.size1_out(0) == 3 * H
    nu_hist, tau_hist, tau_future = random_inputs(mlp, 16, H, seed=3)
    ref = mlp.predict(nu_hist, tau_hist, tau_future)  # float64 torch copy
    for i in range(len(ref)):
        out = np.array(f(nu_hist[i].ravel(), tau_hist[i].ravel(), tau_future[i].ravel())).ravel()
        np.testing.assert_allclose(out.reshape(H, 3), ref[i], rtol=0, atol=1e-9)


def test_msmlp_transition_matches_predict(mlp, data):
    tr = mlp.transition(H)
    assert tr.structure == "condensed" and tr.horizon == H
    assert tr.x.shape == (15 + 8, 1) and tr.u.shape == (2 * H, 1)
    f = ca.Function("f", [tr.x, tr.u], [tr.nu_horizon, tr.nu, tr.x_next])
    w = val_windows(mlp, data[1])
    ref = mlp.predict(w.nu_hist, w.tau_hist, w.tau_future)
    for i in (0, 17, len(w) - 1):
        x0 = tr.initial_state(w.nu_hist[i], w.tau_hist[i])
        nu_h, nu_k, x1 = (np.array(v).ravel() for v in f(x0, w.tau_future[i].ravel()))
        np.testing.assert_allclose(nu_h.reshape(H, 3), ref[i], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(nu_k, w.nu_hist[i, -1])
        np.testing.assert_array_equal(x1, x0)


def torch_states(state):
    """nn.LSTM's (h, c) or nn.GRU's h as a tuple of (layers, B, width) tensors."""
    return tuple(state) if isinstance(state, tuple) else (state,)


def ca_outputs(out):
    """A casadi.Function call's outputs as a list of flat arrays (one output comes back bare)."""
    return [np.array(v).ravel() for v in (out if isinstance(out, (tuple, list)) else [out])]


@pytest.mark.parametrize("fixture", ENCODER_DECODERS)
def test_seq2seq_casadi_pieces_equal_torch_float64(fixture, request):
    model = request.getfixturevalue(fixture)
    fns = model.casadi_functions()
    net = model.net64()
    norm = model.normalization
    L, n = model.config.layers, model.config.width
    nu_hist, tau_hist, tau_future = random_inputs(model, 8, 3, seed=4)
    with torch.no_grad():
        st_t = torch_states(net.encode(torch.from_numpy(norm.nu.normalize(nu_hist)),
                                       torch.from_numpy(norm.tau.normalize(tau_hist))))
    assert len(st_t) == len(model.state_names)  # LSTM (h, c), GRU (h,)
    for i in range(len(nu_hist)):
        ref = [s[:, i, :].numpy().ravel() for s in st_t]  # layers stacked bottom to top
        enc = ca_outputs(fns["f_enc_vel"](nu_hist[i].ravel(), tau_hist[i].ravel()))
        # the NumPy encoder used in the preparation step
        enc_np = model.encode(nu_hist[i], tau_hist[i])
        for a, b, r in zip(enc, enc_np, ref, strict=True):
            np.testing.assert_allclose(a, r, rtol=0, atol=1e-9)
            np.testing.assert_allclose(b, r, rtol=0, atol=1e-9)
        # one decoder step and the head
        tau = tau_future[i, 0]
        state = tuple(s[:, i:i + 1].contiguous() for s in st_t)
        with torch.no_grad():
            out, nxt_t = net.decoder(torch.from_numpy(norm.tau.normalize(tau)).reshape(1, 1, 2),
                                     state if len(state) > 1 else state[0])
            nu_t = norm.nu.denormalize(net.head(out).numpy().ravel())
        nxt = ca_outputs(fns["f_dec"](tau, *ref))
        for a, r in zip(nxt, torch_states(nxt_t), strict=True):
            np.testing.assert_allclose(a, r.numpy().ravel(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.array(fns["f_head_vel"](nxt[0])).ravel(), nu_t, rtol=0, atol=1e-9)
    assert enc[0].shape == (L * n,)


@pytest.mark.parametrize("fixture", ENCODER_DECODERS)
@pytest.mark.parametrize("horizon", [H, 2 * H + 1])  # the recursive decoder allows any horizon
def test_seq2seq_transition_rollout_matches_predict(fixture, horizon, request):
    model = request.getfixturevalue(fixture)
    tr = model.transition(horizon)
    m = model.config.layers * model.config.width
    k = 2 if model.name == "seq2seq" else 1  # x = [nu; h; c] for the LSTM, [nu; h] for the GRU
    assert tr.structure == "recursive" and tr.x.shape == (3 + k * m, 1) and tr.u.shape == (2, 1)
    f = ca.Function("f", [tr.x, tr.u], [tr.x_next, tr.nu])
    nu_hist, tau_hist, tau_future = random_inputs(model, 4, horizon, seed=5)
    ref = model.predict(nu_hist, tau_hist, tau_future)
    assert ref.shape == (4, horizon, 3)
    for i in range(len(ref)):
        x = tr.initial_state(nu_hist[i], tau_hist[i])
        np.testing.assert_array_equal(np.array(f(x, tau_future[i, 0])[1]).ravel(), nu_hist[i, -1])
        rollout = []
        for j in range(horizon):
            x = np.array(f(x, tau_future[i, j])[0]).ravel()
            rollout.append(x[:3])
        np.testing.assert_allclose(np.array(rollout), ref[i], rtol=0, atol=1e-9)


def test_exported_functions_are_mx(mlp, s2s, gru):
    assert mlp.casadi_function().is_a("MXFunction")
    assert isinstance(mlp.transition(H).nu_horizon, ca.MX)
    for m in (s2s, gru):
        assert all(f.is_a("MXFunction") for f in m.casadi_functions().values())
        assert isinstance(m.transition(H).x_next, ca.MX)


# --------------------------------------------------------------------------- artifacts

@pytest.mark.parametrize("fixture", ["mlp", "s2s", "gru"])
def test_save_load_round_trip(fixture, data, tmp_path, request):
    model = request.getfixturevalue(fixture)
    folder = model.save(tmp_path / "model")
    meta = json.loads((folder / "model.json").read_text())
    assert meta["model"] == model.name and meta["train_hash"] == data[0].content_hash()
    assert meta["val_hash"] == data[1].content_hash() and meta["horizon"] == H
    assert {"epochs_run", "best_epoch", "best_val_loss", "train_time_s"} <= set(meta["training"])
    loaded = load_predictor(folder)
    assert type(loaded) is type(model) and loaded.config == model.config
    assert loaded.artifact_hash() == model.artifact_hash()
    args = random_inputs(model, 5, H, seed=6)
    np.testing.assert_array_equal(loaded.predict(*args), model.predict(*args))
    assert type(model).load(folder, expect_train_hash=data[0].content_hash()).train_hash == meta["train_hash"]
    assert not list(tmp_path.glob(".*partial"))  # the staging folder is gone


def test_dataset_hash_mismatch_is_reported(mlp, data, tmp_path):
    folder = mlp.save(tmp_path / "m")
    with pytest.raises(ArtifactError, match="trained on dataset"):
        MSMLP.load(folder, expect_train_hash=data[1].content_hash())


def test_incomplete_or_corrupt_folders_are_refused(mlp, tmp_path):
    good = mlp.save(tmp_path / "good")

    def copy(name):
        import shutil

        return shutil.copytree(good, tmp_path / name)

    with pytest.raises(FileNotFoundError, match="no such model folder"):
        MSMLP.load(tmp_path / "absent")
    f = copy("no_weights")
    (f / WEIGHTS_FILE).unlink()
    with pytest.raises(FileNotFoundError, match=WEIGHTS_FILE):
        MSMLP.load(f)
    f = copy("no_meta")
    (f / "model.json").unlink()
    with pytest.raises(FileNotFoundError, match="model.json"):
        MSMLP.load(f)
    f = copy("truncated")
    raw = (f / WEIGHTS_FILE).read_bytes()
    (f / WEIGHTS_FILE).write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ArtifactError, match="weights.pt: cannot be read"):
        MSMLP.load(f)
    f = copy("corrupt_json")
    (f / "model.json").write_text('{"model": "msmlp", "config": ')
    with pytest.raises(ArtifactError, match="model.json: not valid JSON"):
        MSMLP.load(f)
    f = copy("wrong_shapes")  # a consistent JSON for width 12, weights of width 16
    meta = json.loads((f / "model.json").read_text())
    meta["config"]["width"] = meta["architecture"]["width"] = 12
    (f / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ArtifactError, match=r"hidden\.0\.weight.*shape \(16, 35\).*needs \(12, 35\)"):
        MSMLP.load(f)
    f = copy("wrong_model")
    with pytest.raises(ArtifactError, match="holds model 'msmlp', expected 'seq2seq'"):
        Seq2Seq.load(f)
    f = copy("no_norm")
    meta = json.loads((f / "model.json").read_text())
    del meta["normalization"]
    (f / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ArtifactError, match="normalization"):
        MSMLP.load(f)
    f = copy("arch_mismatch")
    meta = json.loads((f / "model.json").read_text())
    meta["architecture"]["layers"] = 3
    (f / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ArtifactError, match="does not follow from its config"):
        MSMLP.load(f)


def test_failed_save_keeps_the_old_folder(mlp, tmp_path, monkeypatch):
    folder = mlp.save(tmp_path / "m")
    before = (folder / WEIGHTS_FILE).read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        mlp.save(folder)
    assert (folder / WEIGHTS_FILE).read_bytes() == before
    assert MSMLP.load(folder).artifact_hash() == mlp.artifact_hash()


def test_several_records_train_without_crossing_boundaries(data):
    a, b = fossen_record(150, seed=3), fossen_record(150, seed=4)
    m = small_mlp(epochs=1).fit([a, b], data[1], progress=False)
    per_record = len(make_windows(a.nu, a.tau, m.vel_history, m.thrust_history, H))
    assert m.training["n_train_windows"] == 2 * per_record
    assert m.train_hash not in (a.content_hash(), b.content_hash())


@pytest.mark.parametrize("fixture", ["s2s", "gru"])
def test_longer_histories_use_the_latest_samples(fixture, request):
    s2s = request.getfixturevalue(fixture)
    nu_hist, tau_hist, tau_future = random_inputs(s2s, 3, H, seed=7)
    longer = (np.concatenate([np.zeros((3, 4, 3)), nu_hist], axis=1),
              np.concatenate([np.ones((3, 2, 2)), tau_hist], axis=1))
    np.testing.assert_array_equal(s2s.predict(*longer, tau_future), s2s.predict(nu_hist, tau_hist, tau_future))
    np.testing.assert_array_equal(s2s.transition(H).initial_state(longer[0][0], longer[1][0]),
                                  s2s.transition(H).initial_state(nu_hist[0], tau_hist[0]))


@pytest.mark.parametrize("fixture", ["s2s", "s2s_deep"])
def test_seq2seq_analytic_jacobian_matches_ad(fixture, request):
    model = request.getfixturevalue(fixture)
    tr = model.transition(H)
    if model.config.layers > 1:  # deeper decoders are left to CasADi's AD
        assert tr.hooks.jacobian is None
        return
    J = tr.hooks.jacobian
    Jad = ca.jacobian(tr.x_next, ca.vertcat(tr.x, tr.u))
    assert J.shape == Jad.shape
    f = ca.Function("f", [tr.x, tr.u], [J, Jad])
    nu_hist, tau_hist, tau_future = random_inputs(model, 3, 1, seed=8)
    for i in range(3):
        a, b = f(tr.initial_state(nu_hist[i], tau_hist[i]), tau_future[i, 0])
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-9)
    assert model.transition(H, analytic_jacobian=False).hooks.jacobian is None
