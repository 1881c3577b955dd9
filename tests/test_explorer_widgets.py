"""The explorer notebook's widget path, without a kernel: its interact is built
from the notebook's own cells, a slider is moved, and the redrawn subject is
predict's. (The notebook test runs headless, where widgets are not built.)"""

import os
from pathlib import Path

import matplotlib
import nbformat
import pandas as pd
import pytest

NOTEBOOK = Path(__file__).resolve().parent.parent / "notebooks" / "05_explorer.ipynb"


def test_the_explorer_s_sliders_redraw_the_subject(monkeypatch):
    widgets = pytest.importorskip("ipywidgets")
    import hipjax

    matplotlib.use("Agg")
    monkeypatch.delenv("HIPJAX_HEADLESS", raising=False)
    cells = [c.source for c in nbformat.read(NOTEBOOK, as_version=4).cells
             if c.cell_type == "code"]
    ns = {}
    exec(cells[0], ns)  # noqa: S102  (the notebook's definitions)
    exec(cells[1], ns)  # noqa: S102  (its interact: draws the default subject once)
    assert ns["w"] is widgets
    controls = {c.description: c for c in ns["_"].widget.children
                if hasattr(c, "description")}
    assert float(ns["last"]["out"].height_m) == pytest.approx(1.65)
    controls["height_m"].value = 1.80
    controls["floor"].value = "soft"
    out = ns["last"]["out"]
    assert float(out.height_m) == pytest.approx(1.80) and out.floor == "soft"
    # The redrawn peak is predict's for the same subject (the explorer adds
    # gradients=True, which leaves the peak as it is: 1e-12).
    subject = pd.DataFrame([{"sex": "F", "height_m": 1.80, "mass_kg": 65.0,
                             "fall": "jackknife", "floor": "soft"}])
    # under the recommended set by default (its tissue stops at its thickness:
    # lau2022's default subject was flagged past it, and users learnt to ignore it)
    expected = hipjax.predict(subject, parameter_set="hipjax-calibrated")
    assert float(out.peak_force_N) == pytest.approx(float(expected.peak_force_N[0]), rel=1e-12)
    assert "exceeds the tissue thickness" not in out.warnings
    controls["parameter_set"].value = "lau2022"
    expected = hipjax.predict(subject)
    assert float(ns["last"]["out"].peak_force_N) == pytest.approx(
        float(expected.peak_force_N[0]), rel=1e-12)
    assert os.environ.get("HIPJAX_HEADLESS") is None
