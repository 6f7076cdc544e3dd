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
