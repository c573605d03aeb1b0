"""benchmarks/tvlg_fit.py's error of a fitted action response on an action deviation, against the deviation's effect."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import tvlg_fit


def test_deviation_errors_are_0_for_the_true_response_and_the_effect_for_twice_it() -> None:
    rng = np.random.default_rng(0)
    true = rng.normal(size=(50, 4, 2))
    scale = np.array([1.0, 2.0, 0.5, 1.0])
    precision = np.tile(np.diag([1.0, 1.0, 1.0, 1.0, 4.0, 4.0]), (50, 1, 1))  # the actions' block: variance 1/4
    error, signal, norm = tvlg_fit.deviation_errors(true, true, precision, scale, np.random.default_rng(1))
    np.testing.assert_allclose(error, 0.0)
    deviation = np.random.default_rng(1).normal(0.0, tvlg_fit.DEVIATION_STD, size=(50, 2))
    np.testing.assert_allclose(signal, np.linalg.norm(np.einsum("bij,bj->bi", true, deviation) / scale, axis=1))
    np.testing.assert_allclose(norm, 2.0 * np.linalg.norm(deviation, axis=1) / np.sqrt(2))  # sqrt(du^T 4 I du / 2)
    error, signal, _ = tvlg_fit.deviation_errors(2 * true, true, precision, scale, np.random.default_rng(1))
    np.testing.assert_allclose(error, signal)
    bands = tvlg_fit.by_excitation([(error, signal, norm)])
    assert len(bands) == 10 and sum(b["steps"] for b in bands) >= 50
    assert all(b["ratio"] == pytest.approx(1.0) for b in bands)
