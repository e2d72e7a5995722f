"""Golden numbers of the quick Heron study, seed 0: a refactor that claims "same numbers" proves it here.

The study is `usv-nmpc reproduce --quick --no-robustness --seed 0` on the built-in Heron (the session
fixture `quick_study` in conftest.py, shared with test_reproduce.py, so the suite runs it once). Its
numbers are compared bit for bit with tests/golden/heron_quick_seed0.json:
- the collected train and val records (sha256 of the CSVs, clean and noisy);
- the Fossen parameters (Table 4.2);
- MSE(H) of every model (results.json identification_mse; H = 5 in a quick study);
- the closed-loop fits of the velocity tasks, clean and noisy (velocity.fit, velocity.noisy_fit);
- the star map's completion time and the S map's mean distance, with each run's status.

Exact, not within a tolerance, because the study runs under fixed kernels (GOLDEN_ENV in
golden_study.py): PyTorch's ATen at AVX2, MKL in its reproducible COMPATIBLE branch, oneDNN capped at
AVX2, OpenBLAS's Haswell kernels, NumPy's AVX2 loops, one thread. Left to detect the CPU, the libraries
pick other kernels on other CPUs, and the numbers move: OpenBLAS's choice alone moves the Fossen
parameters by up to 7e-14 (relative), and the networks' training carries a last-bit change on (up to
4e-5 in this study between AVX-512 and AVX2 kernels; the full study's S-map distance of Seq2Seq was
0.440 m on an AMD EPYC, 0.365 m on an Intel Xeon). Another CPU's kernels only sum in another order,
as a refactor that reorders a sum does: a tolerance wide enough for the first lets the second
through. Under named kernels the records and Fossen came out the same on an Intel Xeon and an AMD
EPYC; the networks' numbers differ between the two from the 7th significant digit on, so they are
pinned per CPU vendor, each exactly (a vendor with none written skips that test, saying so).
docs/golden.md has the measurements.

On a machine without those kernels (not x86-64, no AVX2/FMA, PyTorch without MKL) the study still runs
for test_reproduce.py and these tests are skipped, saying why.

When a change is meant to move the numbers, write them again and say in the commit why they moved:
    PYTHONPATH=src python tests/golden_study.py --write
"""
import math

import pytest

from golden_study import RECORDS_AND_FOSSEN, NETWORKS, check, cpu_vendor, golden_set, mismatches, read_golden, table


@pytest.fixture(scope="module")
def golden():
    return read_golden()


def _golden_run(quick_study):
    if not quick_study.golden:
        pytest.skip(f"the golden numbers hold under the golden kernels only: {quick_study.why_not}")
    return quick_study


@pytest.mark.slow
def test_records_fossen_fit_and_fossen_closed_loop_are_the_golden_numbers(quick_study, golden):
    run = _golden_run(quick_study)
    problem = check(run, golden, groups=(RECORDS_AND_FOSSEN,))
    assert not problem, problem


@pytest.mark.slow
def test_network_numbers_are_the_golden_numbers(quick_study, golden):
    run = _golden_run(quick_study)
    if golden_set(golden, NETWORKS) is None:
        pytest.skip(f"no golden network numbers for {cpu_vendor()} CPUs (written for {', '.join(golden[NETWORKS])}): "
                    "write them on this machine with `PYTHONPATH=src python tests/golden_study.py --write`")
    problem = check(run, golden, groups=(NETWORKS,))
    assert not problem, problem


def test_a_one_bit_change_a_missing_and_a_new_quantity_each_show_in_the_table(golden):
    expected = golden[RECORDS_AND_FOSSEN]
    key = "fossen.params.alpha1"
    a1 = expected[key]
    got = {k: v for k, v in expected.items() if not k.startswith("dataset.train.csv")}
    got |= {key: math.nextafter(a1, 2.0), "fossen.params.alpha6": 0.1}
    rows = mismatches(expected, got)
    assert [r[0] for r in rows] == ["dataset.train.csv.sha256", key, "fossen.params.alpha6"]
    text = table(rows)
    assert text.splitlines()[0].split() == ["quantity", "expected", "got", "tolerance", "rel.", "diff"]
    assert repr(a1) in text and repr(math.nextafter(a1, 2.0)) in text and "exact" in text
    assert "(missing)" in text and "(not pinned)" in text
    assert mismatches(expected, dict(expected)) == []
