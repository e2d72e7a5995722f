"""The job engines: the same training jobs give the same numbers and weights on the local pool and
on Ray (loopback only), a killed Ray worker is retried, a killed driver resumes from the cache.
Jobs that must be caught running wait at a gate (tests/engine_jobs.py), so no kill races a job's end."""
from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import tarfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from usv_nmpc.engine import EngineError, Job, JobError, LocalEngine, RayEngine, make_engine
from usv_nmpc.engine.cache import JobCache, run_cached
from usv_nmpc.engine.payloads import pack_folder, unpack_folder
from usv_nmpc.experiments.jobs import dataset_payload, payload_dataset

import engine_jobs

TRAIN = "usv_nmpc.experiments.jobs:train_predictor_job"
GATE = "engine_jobs:wait_at_gate"  # tests/engine_jobs.py
TESTS = Path(__file__).resolve().parent


def training_jobs(epochs: int = 6) -> list[Job]:
    """Two MS-MLP and two Seq2Seq fits on a short dataset collected from the built-in plant."""
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.models import network_models

    train = dataset_payload(collect_dataset(60.0, seed=3, progress=False))
    val = dataset_payload(collect_dataset(30.0, seed=4, progress=False))
    jobs = []
    for i, model in enumerate(network_models()[:2] * 2):
        cfg = {"layers": 1, "width": 8, "epochs": epochs, "batch_size": 64, "seed": i}
        jobs.append(Job(f"{model} H=5 1x8 seed={i}", TRAIN,
                        {"model": model, "horizon": 5, "config": cfg, "train": train, "val": val}, cost=1.0 + i))
    return jobs


def weights(result: dict, tmp: Path) -> dict[str, bytes]:
    """The raw tensor bytes of a job's returned model folder, read back through the models API."""
    from usv_nmpc.models import load_predictor

    folder = unpack_folder(result["artifact"], tmp / result["artifact_hash"][:16])
    model = load_predictor(folder)
    assert model.artifact_hash() == result["artifact_hash"]
    return {k: np.ascontiguousarray(v).tobytes() for k, v in model.numpy_weights().items()}


def assert_same(a: dict[str, dict], b: dict[str, dict], tmp: Path) -> None:
    """Same jobs, same metrics to the last digit, same weight bytes (times excluded)."""
    assert sorted(a) == sorted(b)
    for key in a:
        ra, rb = a[key], b[key]
        for field in ("config", "history", "artifact_hash"):
            assert ra[field] == rb[field], (key, field)
        drop = {"train_time_s"}
        assert {k: v for k, v in ra["training"].items() if k not in drop} == \
               {k: v for k, v in rb["training"].items() if k not in drop}, key
        assert weights(ra, tmp / "a") == weights(rb, tmp / "b"), key


@pytest.fixture(scope="module")
def jobs():
    return training_jobs()


@pytest.fixture(scope="module")
def reference(jobs):
    """The jobs run in this process (LocalEngine with one worker)."""
    return LocalEngine(workers=1).run(jobs, progress=False)


# ------------------------------------------------------------------------------------------ engines


def test_training_jobs_learn(jobs, reference):
    assert sorted(reference) == sorted(j.key for j in jobs)
    for r in reference.values():
        assert r["training"]["best_val_loss"] < r["training"]["initial_val_loss"]
    assert len({r["artifact_hash"] for r in reference.values()}) == len(jobs)  # seeds differ -> weights differ


def assert_epochs_reported(seen: list[tuple[str, float]], jobs) -> None:
    """Every job reported its epochs to the driver, in order, up to done."""
    for job in jobs:
        fr = [f for k, f in seen if k == job.key]
        assert fr and fr == sorted(fr) and fr[-1] == 1.0, (job.key, fr)


def test_process_pool_and_ray_give_identical_results(jobs, reference, ray_cluster, tmp_path):
    seen = []
    local = LocalEngine(workers=2).run(jobs, progress=False, on_progress=lambda k, f: seen.append((k, f)))
    assert_same(reference, local, tmp_path / "local")
    assert_epochs_reported(seen, jobs)
    returned, seen = [], []
    with RayEngine() as ray_engine:  # joins the test's loopback Ray
        assert ray_engine.workers == 2
        remote = ray_engine.run(jobs, progress=False, on_result=lambda job, r: returned.append(job.key),
                                on_progress=lambda k, f: seen.append((k, f)))
    assert sorted(returned) == sorted(j.key for j in jobs)
    assert_same(reference, remote, tmp_path / "ray")
    assert_epochs_reported(seen, jobs)
    assert ray_cluster.is_initialized()  # the engine leaves a Ray it did not start running


def _gated(job: Job, gate: Path, name: str) -> Job:
    """`job` behind a gate (tests/engine_jobs.py): it waits there until the test opens it, then runs."""
    return Job(job.key, GATE, {"gate": str(gate), "name": name, "inner": {"fn": job.fn, "payload": dict(job.payload)}},
               cost=job.cost)


def _wait_for(condition, proc=None, what: str = "", guard_s: float = 300.0):
    """Until condition() holds (polled; the guard only turns a hang into a failure)."""
    deadline = time.monotonic() + guard_s
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process ended before {what}: {proc.stderr.read().decode()[-2000:]}")
        assert time.monotonic() < deadline, f"never saw {what}"
        time.sleep(0.02)


def test_killed_ray_worker_is_retried_with_identical_results(ray_cluster, tmp_path):
    """The victim waits at a gate, so it is surely running when its worker is killed; the gate
    opens only after the kill, and the retried job then trains."""
    jobs = training_jobs()
    victim = jobs[0]
    gate = tmp_path / "gate"
    gate.mkdir()
    killed: list[int] = []

    def kill_then_open():
        _wait_for(lambda: engine_jobs.started(gate), what="the victim at its gate")
        pid = engine_jobs.started(gate)[0]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)
        engine_jobs.open_gate(gate)

    killer = threading.Thread(target=kill_then_open, daemon=True)
    killer.start()
    with RayEngine(max_retries=2) as ray_engine:
        remote = ray_engine.run([_gated(victim, gate, "victim"), *jobs[1:]], progress=False)
    killer.join(60)
    assert killed, "the worker running the job was never killed"
    pids = engine_jobs.started(gate)
    assert len(pids) == 2 and pids[1] != killed[0]  # a second attempt, in another worker
    assert_same(LocalEngine(workers=1).run([victim], progress=False), {victim.key: remote[victim.key]}, tmp_path)
    assert sorted(remote) == sorted(j.key for j in jobs)


def test_failing_job_raises_job_error_naming_it(ray_cluster):
    bad = Job("bad job", "math:sqrt", {"x": 1})  # sqrt(dict) raises TypeError in the worker
    for engine in (LocalEngine(workers=1), RayEngine()):
        with pytest.raises(JobError, match="bad job.*TypeError"):
            engine.run([bad], progress=False)


# ------------------------------------------------------------------------------------------ resume

DRIVER = """
import sys
sys.path.insert(0, {tests!r})
from pathlib import Path
from test_engine import _gated, training_jobs
from usv_nmpc.engine import LocalEngine
from usv_nmpc.engine.base import ordered
from usv_nmpc.engine.cache import JobCache, run_cached
jobs = ordered(training_jobs())  # the order they run in; all but the first wait at a gate that stays shut
jobs = jobs[:1] + [_gated(j, Path({gate!r}), str(i)) for i, j in enumerate(jobs[1:])]
run_cached(LocalEngine(workers=1), jobs, JobCache({cache!r}), progress=False)
"""


def test_sigkilled_driver_resumes_with_only_the_missing_jobs(jobs, reference, tmp_path):
    cache, gate = JobCache(tmp_path / "stage"), tmp_path / "gate"
    gate.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", DRIVER.format(tests=str(TESTS), cache=str(cache.folder),
                                                                 gate=str(gate))],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:  # one job finished and stored, the next one running (held at its gate): kill the driver
        _wait_for(lambda: cache.keys() and engine_jobs.started(gate), proc, "a stored job and a running one")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    finished = cache.keys()
    assert len(finished) == 1
    rerun: list[str] = []
    results = run_cached(LocalEngine(workers=1), jobs, cache, progress=False,
                         on_result=lambda job, r: rerun.append(job.key))
    assert sorted(rerun) == sorted(j.key for j in jobs if j.key not in finished)
    assert_same(reference, results, tmp_path / "cmp")
    again: list[str] = []
    run_cached(LocalEngine(workers=1), jobs, cache, progress=False, on_result=lambda job, r: again.append(job.key))
    assert again == []


# ------------------------------------------------------------------------------------------ pieces


def test_cache_round_trips_bytes_and_floats_exactly(tmp_path):
    cache = JobCache(tmp_path)
    blob = os.urandom(1000)
    result = {"mse": 0.1 + 0.2, "tiny": 5e-324, "nan": float("nan"), "inf": -np.inf, "rows": [(1, 2.5)],
              "arr": np.array([1.5, np.nan]), "nested": {"a": blob},
              "artifact": b"x" * 10}
    assert not cache.done("k 1")
    cache.put("k 1", result)
    back = cache.get("k 1")
    assert cache.done("k 1") and cache.keys() == ["k 1"]
    assert back["mse"] == 0.1 + 0.2 and back["tiny"] == 5e-324 and np.isnan(back["nan"])
    assert back["inf"] == -np.inf and back["arr"][0] == 1.5 and np.isnan(back["arr"][1])
    assert back["rows"] == [[1, 2.5]] and back["nested"]["a"] == blob and back["artifact"] == b"x" * 10


def test_cache_entry_with_a_lost_or_altered_side_file_is_not_done(tmp_path):
    cache = JobCache(tmp_path)
    cache.put("k", {"artifact": b"weights"})
    (bin_file,) = tmp_path.glob("*.bin")
    bin_file.write_bytes(b"weightz")
    assert not cache.done("k")
    bin_file.unlink()
    assert not cache.done("k")


def test_pack_folder_is_deterministic_and_unpack_refuses_escaping_paths(tmp_path):
    src = tmp_path / "model"
    (src / "sub").mkdir(parents=True)
    (src / "a.json").write_text("{}")
    (src / "sub" / "w.bin").write_bytes(b"\x00\x01")
    first = pack_folder(src)
    os.utime(src / "a.json", (1, 1))
    assert pack_folder(src) == first
    out = unpack_folder(first, tmp_path / "copy")
    assert (out / "sub" / "w.bin").read_bytes() == b"\x00\x01" and (out / "a.json").read_text() == "{}"
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("../evil")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(tarfile.TarError):
        unpack_folder(buf.getvalue(), tmp_path / "bad")
    assert not (tmp_path / "evil").exists() and not (tmp_path / "bad").exists()


def test_payload_dataset_refuses_changed_content(jobs):
    d = dict(jobs[0].payload["train"])
    ds = payload_dataset(d)
    assert ds.content_hash() == d["hash"]
    d["nu"] = d["nu"] + 1e-3
    with pytest.raises(ValueError, match="content hash"):
        payload_dataset(d)


def test_make_engine_names_and_missing_ray(monkeypatch):
    assert isinstance(make_engine("local", workers=3), LocalEngine) and make_engine("local", workers=3).workers == 3
    with pytest.raises(ValueError, match="unknown engine 'dask'"):
        make_engine("dask")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(EngineError, match=r"pip install 'usv-nmpc\[cluster\]'"):
        make_engine("ray")


def test_ray_address_without_a_cluster_fails_in_one_line(monkeypatch):
    import socket

    ray = pytest.importorskip("ray")
    monkeypatch.setattr(ray, "is_initialized", lambda: False)  # as in a fresh driver
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(EngineError, match=f"no Ray cluster at 127.0.0.1:{port}.*ray start --head"):
        make_engine("ray", address=f"127.0.0.1:{port}")
    with pytest.raises(EngineError, match="must be host:port"):
        make_engine("ray", address="headnode")


def test_duplicate_job_keys_are_refused():
    job = Job("same", "math:sqrt", {})
    with pytest.raises(ValueError, match="two jobs share the key 'same'"):
        LocalEngine(1).run([job, job], progress=False)


def test_job_progress_in_a_log_is_a_line_with_jobs_done_and_time_left(monkeypatch, capsys):
    from usv_nmpc.engine.base import JobBar

    monkeypatch.setenv("USV_NMPC_LOG_EVERY", "1e-9")  # every update prints (a minute by default)
    jobs = [Job(f"k{i}", "math:sqrt", {}, cost=c) for i, c in enumerate((1.0, 3.0))]
    bar = JobBar(jobs, "robustness grid", enabled=True)  # stderr is no terminal under pytest
    assert bar.shown
    bar.advance("k1", 0.5)
    bar.finish(jobs[0])
    bar.close()
    err = capsys.readouterr().err.splitlines()
    assert "\r" not in "".join(err) and any(s.startswith("robustness grid: 38%") for s in err)  # 1.5 of 4
    assert any("jobs 1/2" in s and "left" in s for s in err) and "done in" in err[-1]
    bar = JobBar(jobs, "quiet", enabled=False)
    bar.finish(jobs[0])
    bar.close()
    assert capsys.readouterr().err == ""


# ------------------------------------------------------------------------------------------ exit

POOL = """
import sys
sys.path.insert(0, {tests!r})
from usv_nmpc.engine import Job, LocalEngine
engine = LocalEngine(workers=2)
out = engine.run([Job(f"chatty {{i}}", "engine_jobs:chatty_job") for i in range(40)], progress=False)
engine.close()
print(len(out))
"""


def test_a_pool_whose_progress_nobody_watches_still_exits():
    """40 jobs x 100 progress reports, nobody watching: more than a pipe holds. The workers must
    still exit when the pool closes (they used to wait forever to flush the reports)."""
    proc = subprocess.run([sys.executable, "-c", POOL.format(tests=str(TESTS))], capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0 and proc.stdout.strip() == "40", proc.stderr[-2000:]
