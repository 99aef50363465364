"""Per-body sweeps (mannequin.sweep): in process and on a 2-worker LocalCluster the coverage
of a small population is the same table, number for number; a failing body is reported with
its reason and the sweep goes on."""

import math

import numpy as np
import pytest

from mannequin.sweep import BodyResult, Progress, failure_summary, failures, run_per_body


def _population():
    """Four seeded population bodies and a fifth outside the body model's parameter box."""
    from mannequin.geometry.body import sample_population

    pop = sample_population(4, seed=1)
    return pop + [("female", {**pop[1][1], "height": 2.0})]


def test_serial_and_two_workers_give_the_same_coverage_table():
    from mannequin.cli.coverage import coverage_table, failures_line
    from mannequin.planning.coverage import DIMENSIONS, coverage

    pop = _population()
    serial = coverage(population=pop, workers=1)
    local = coverage(population=pop, workers=2)
    for cov in (serial, local):
        assert cov.sexes == ["male", "female", "male", "female", "female"]
        assert cov.failed == 1 and cov.failures[0][0] == 4
        assert "height" in cov.failures[0][1] and "must be in [0, 1]" in cov.failures[0][1]
        assert all(np.isnan(cov.measurements[k][4]) for k in DIMENSIONS)
        assert not any(cov.covered[k][4] for k in cov.covered)
        w = cov.measurements["shoulder_width"][:4]
        assert np.all((w > 0.3) & (w < 0.5))  # adult shoulder widths [m]
    for k in DIMENSIONS:
        # the same to the measurements' precision: the workers' BLAS runs single-threaded
        # (distributed sets OMP_NUM_THREADS=1 in them), this process's may split its sums over
        # threads, and a last-bit difference can move where the hinge search (geometry.measure,
        # xatol 3e-6 of its interval) stops
        np.testing.assert_allclose(serial.measurements[k], local.measurements[k], rtol=1e-6, atol=0)
        np.testing.assert_array_equal(serial.covered[k], local.covered[k])
    assert np.all(serial.body_time_s[:4] > 0) and np.all(local.body_time_s[:4] > 0)
    table = coverage_table(serial)
    assert table == coverage_table(local)
    assert "failed bodies" in table and "1 of 3" in table and "0 of 2" in table
    line = failures_line(local)
    assert line.startswith("1 of 5 bodies failed: body 4 (female): ValueError: ") and "height" in line


def test_a_body_that_raises_is_reported_and_the_others_are_kept():
    r = run_per_body(math.sqrt, [4.0, 9.0, -1.0, 16.0], workers=1, progress=False)
    assert [x.index for x in r] == [0, 1, 2, 3]
    assert [x.value for x in r] == [2.0, 3.0, None, 4.0]
    assert [x.ok for x in r] == [True, True, False, True]
    assert r[2].error == "ValueError: math domain error" and r[2].time_s >= 0.0
    assert failures(r) == [(2, "ValueError: math domain error")]
    assert failure_summary(failures(r), len(r)) == "1 of 4 bodies failed: body 2: ValueError: math domain error"
    assert failure_summary([], 4) == ""


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers must be >= 1"):
        run_per_body(math.sqrt, [1.0], workers=0)


def test_progress_line_counts_bodies_and_estimates_the_rest(capsys):
    import io

    stream = io.StringIO()  # not a terminal: a line at every tenth and at the end
    p = Progress(20, "sweep", stream=stream)
    for i in range(20):
        p.update(failed=i == 3)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 11 and lines[-1].startswith("sweep: 20/20 bodies (1 failed), ")
    assert lines[-1].endswith("ETA 0:00") and "2/20 bodies (0 failed)" in lines[1]


def test_coverage_command_runs_in_process(tmp_path, capsys):
    from mannequin.cli.main import main

    rc = main(["coverage", "--bodies", "1", "--seed", "1", "--workers", "1", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert rc == 0
    assert "all 2 bodies measured" in out.out and "failed bodies" in out.out
    assert "coverage: 2/2 bodies (0 failed)" in out.err
    assert (tmp_path / "coverage.json").exists() and (tmp_path / "coverage.png").exists()


def test_body_result_defaults_to_a_success():
    assert BodyResult(0, 1.5).ok and not BodyResult(1, error="x").ok
