"""bench_calibration's reduction of its measurements to the predictor's calibration values."""

import pytest

from bench.bench_calibration import values_of
from mannequin.physics.predictor import CALIBRATED


def test_values_are_the_worst_error_and_the_median_time_of_each_level():
    rows = []
    for command, scale in (("a", 1.0), ("b", 2.0), ("c", 4.0)):
        rows.append({"level": "reference", "command": command, "hausdorff_to_reference_mm": 0.0, "time_s": 100 * scale})
        for level, err_mm, t in (("laplacian", 50.0, 0.01), ("fem_pass", 40.0, 2.0), ("coupled", 10.0, 20.0)):
            rows.append({"level": level, "command": command, "hausdorff_to_reference_mm": err_mm * scale, "time_s": t})
    v = values_of(rows)
    assert set(v) == set(CALIBRATED)
    assert v["expected_error_laplacian_m"] == pytest.approx(0.2)  # 50 mm x 4, in metres
    assert v["expected_error_coupled_m"] == pytest.approx(0.04)
    assert v["expected_time_reference_s"] == pytest.approx(200.0)  # median of 100, 200, 400
    assert v["expected_time_fem_pass_s"] == pytest.approx(2.0)
