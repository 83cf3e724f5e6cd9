"""Latency histogram and DiagnosticStatus builders."""

from __future__ import annotations

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from ftsm_crane_control.core.law import Law
from ftsm_crane_control.nodes.diagnostics import LatencyHistogram, Level, format_value, make_array, make_status


@pytest.mark.parametrize("p", [50.0, 90.0, 99.0, 100.0])
def test_percentiles_match_numpy_within_a_bin(p: float) -> None:
    rng = np.random.default_rng(1)
    samples = rng.lognormal(mean=np.log(4e-4), sigma=0.8, size=20000)  # latencies around 0.4 ms
    h = LatencyHistogram()
    for s in samples:
        h.add(float(s))
    exact = float(np.percentile(samples, p, method="inverted_cdf"))
    got = h.percentile(p)
    assert exact <= got <= exact * 10 ** (1 / 120) * 1.0001  # never under, at most one bin (2 %) over
    assert h.count == 20000 and h.max == pytest.approx(samples.max()) and h.mean == pytest.approx(samples.mean())


def test_empty_and_cleared_histograms() -> None:
    h = LatencyHistogram()
    assert math.isnan(h.percentile(50)) and math.isnan(h.mean)
    h.add(0.001)
    h.add(math.nan)  # ignored
    assert h.count == 1 and h.percentile(99) == pytest.approx(0.001)
    h.clear()
    assert h.count == 0 and h.max == 0.0
    with pytest.raises(ValueError, match="percentile must be in"):
        h.percentile(0.0)


def test_status_values_are_formatted_strings() -> None:
    st = make_status("/crane1/ftsm_controller", Level.WARN, "output saturated",
                     {"enabled": True, "law": Law.FTSM, "rate": 999.87654, "count": 3, "lat": math.nan})
    assert st.level == bytes([1]) and st.name == "/crane1/ftsm_controller" and st.hardware_id == "ftsm_crane"
    assert {kv.key: kv.value for kv in st.values} == {
        "enabled": "true", "law": "ftsm", "rate": "999.9", "count": "3", "lat": "nan"}
    arr = make_array(Time(sec=3), [st])
    assert arr.header.stamp.sec == 3 and arr.status == [st]
    assert format_value(False) == "false"
