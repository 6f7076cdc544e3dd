"""The verbs that only read a campaign (``status``, ``report``) never import Ax: the ledger is
the record, and Ax is the engine of the verbs that run trials."""

import json
import subprocess
import sys

from agent.config import Config
from benchmarks.bench_speed import simulated_state

# Both verbs through the command line in one fresh process, then what that process imported.
READ_ONLY = """
import json, sys
from agent.cli import main
codes = [main(["status", sys.argv[1], "--json"]), main(["report", sys.argv[1], "--out", sys.argv[2]])]
print(json.dumps({"codes": codes, "ax": sorted(m for m in sys.modules if m == "ax" or m.startswith("ax."))}))
"""


def test_status_and_report_do_not_import_ax(tmp_path):
    state_path = tmp_path / "S.json"
    simulated_state(Config(), 5, state_path)
    out = subprocess.run([sys.executable, "-c", READ_ONLY, str(state_path), str(tmp_path / "report")],
                         check=True, capture_output=True, text=True)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen["codes"] == [0, 0]
    assert (tmp_path / "report" / "index.html").is_file()
    assert seen["ax"] == []


# status in a fresh process, then which of the heavy libraries that process imported.
STATUS_IMPORTS = """
import json, sys
from agent.cli import main
code = main(["status", sys.argv[1]])
heavy = ("torch", "scipy.signal", "scipy.optimize", "scipy.stats")
print(json.dumps({"code": code, "imported": [m for m in heavy if m in sys.modules]}))
"""


def test_status_on_a_stored_fit_imports_no_torch_and_no_scipy_fits(tmp_path):
    # The campaign stores its surrogate's leave-one-out summary; status then reads the ledger
    # and prints it: torch and scipy's signal, optimize and stats (the priors' fits, the
    # features) cost seconds of imports it does not need (issue 16: status <= 1.5 s).
    from agent.ledger import fit_surrogate
    from agent.state import save_state

    state_path = tmp_path / "S.json"
    state = simulated_state(Config(), 5, state_path)
    state.model_fit = {"completed": 5, "loo": fit_surrogate(state, str(state_path)).loo_summary()}
    # The measured cell as a physics campaign records it (its status line names every quantity).
    state.cell = {"configured": {"stroke_mm": 457.1, "dwell_s": 0.05, "y_span_mm": 400.0},
                  "measured": {"stroke_mm": {"value": 512.0, "sd": 2.0},
                               "dwell_s": {"value": 0.08, "sd": 0.001},
                               "y_span_mm": {"value": 512.0, "sd": 3.0}},
                  "mismatches": ["stroke 457 mm vs 512 ± 2 mm"], "z_gain": 0.1,
                  "frame_law": {"significant": True, "summary": "7.64 Hz → 7.14 Hz (-6.5 %)"}}
    save_state(state_path, state)
    out = subprocess.run([sys.executable, "-c", STATUS_IMPORTS, str(state_path)],
                         check=True, capture_output=True, text=True)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen == {"code": 0, "imported": []}
