"""The notebooks run top to bottom on a fresh kernel (they are products), and
each computes what it says: one value of each is checked against a number
from outside the notebook."""

import os
import json
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))

# notebook -> (expression evaluated in its kernel after the last cell, check, why)
CHECKS = {
    # Lau et al. 2022, Table 3, Case 1M: the paper's model gives 4777 N; hipjax's
    # recovered damping reproduces it to 1.2 % (docs/reproduce.md); 3 % bounds that.
    "01_quickstart": ("float(out.peak_force_N[0])", lambda v: abs(v / 4777 - 1) < 0.03),
    # The paper's own model column, reproduced to a median of 0.88 % (target 1 %).
    "02_reproduce_paper": ("float(t3.hipjax_vs_paper_pct.abs().median())", lambda v: v < 1.0),
    # lau2022 on Laing et al. 2006's subject (Table 3, Case 3): the paper's model
    # gives 1273 N; the recovered damping reproduces it to 5.2 % at most over
    # Table 3 (docs/data-and-calibration.md), under the smooth spring too.
    "03_calibrate": ("float(lau['table3_3'])", lambda v: abs(v / 1273 - 1) < 0.06),
    # Series compliance: no foam floor raises the cohort's mean peak above rigid's,
    # and the softest lowers it most.
    "04_sensitivity_population": (
        "summary.set_index('floor').mean_N.to_dict()",
        lambda v: all(v[f] <= v["rigid"] for f in v) and v["soft"] == min(v.values())),
    # The explorer's default subject (F, 1.65 m, 65 kg, standing fall, rigid floor):
    # its curve's largest sample is at most the refined peak and within 1e-5 of it.
    "05_explorer": ("[float(last['out'].peak_force_N), float(last['curve'].force_N.max())]",
                    lambda v: v[1] <= v[0] <= v[1] * (1 + 1e-5)),
    # The gradient optimum is as good as the best of the grid (the same
    # objective through the same kernel) to 1e-4 relative: the objective's
    # wiggles from the discrete time grid are ~1e-6 (measured 2e-6 between the
    # converged optimum and the nearest grid point), a wrong optimum costs
    # ~1e-2 here. And every catalogue protector lowers the consensus rig's peak.
    "06_hip_protectors": ("[design['objective'], design['grid_best']['objective'], "
                          "float(table.attenuation_percent.min())]",
                          lambda v: v[0] <= v[1] * (1 + 1e-4) and v[2] > 0),
}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_computes_what_it_says(path):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "commit notebooks without outputs"
    assert path.stem in CHECKS, f"{path.name}: add a value check to CHECKS"
    expression, check = CHECKS[path.stem]
    nb.cells.append(nbformat.v4.new_code_cell(
        f"import json as _json\nprint('CHECK=' + _json.dumps({expression}))"))
    # No widgets in the headless kernel: an ipywidgets interact there has hung
    # the client (kernel idle, reply never seen) in clean-clone runs.
    os.environ["HIPJAX_HEADLESS"] = "1"
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    printed = "".join(o.get("text", "") for o in nb.cells[-1].outputs)
    value = json.loads(printed.split("CHECK=", 1)[1])
    assert check(value), f"{path.name}: {expression} = {value}"
