"""configs/paper/study_time.py: a study's wall time summed over its invocations, the runs
done counted over its sweeps, and the summary with each sweep's runs (synthetic sweeps)."""

from __future__ import annotations

import json

from tests.scripts import load_script


def _sweep(folder, runs):
    folder.mkdir(parents=True)
    (folder / "sweep.json").write_text(
        json.dumps({"runs": [{"name": n, "status": s, "wall_s": w} for n, s, w in runs]})
    )


def test_wall_time_sums_invocations_and_counts_done_runs(tmp_path):
    st = load_script("configs/paper/study_time.py")
    _sweep(tmp_path / "fast_phi_2.2", [("seed-1", "done", 100.0), ("seed-2", "interrupted", 40.0)])
    _sweep(tmp_path / "fast_phi_0", [("seed-1", "done", 50.5)])
    st.main([str(tmp_path), "1000", "1600"])
    st.main([str(tmp_path), "2000", "2300"])
    rec = json.loads((tmp_path / "study.json").read_text())
    assert rec["wall_s"] == 900 and len(rec["invocations"]) == 2  # a resumed study: both invocations
    assert rec["runs"] == 2  # the interrupted run is not done
    assert rec["runs_wall_s"] == 190.5
    assert "commit" in rec
    out = tmp_path / "summary.json"
    st.main([str(tmp_path), "--summary", str(out)])
    s = json.loads(out.read_text())
    assert s["wall_s"] == 900 and s["sweeps"]["fast_phi_0"] == [{"run": "seed-1", "status": "done", "wall_s": 50.5}]
    assert [r["run"] for r in s["sweeps"]["fast_phi_2.2"]] == ["seed-1", "seed-2"]
