"""The scanning benchmark's table and figures (evaluation/scan_bench.py) on synthetic records."""

from __future__ import annotations

import json

from inspect_env.evaluation import scan_bench as B


def _episode(kind: str, err: float, ok: bool) -> dict:
    return {
        "surface_kind": kind,
        "success": ok,
        "tracking_error_deg": err,
        "tracking_p95_error_deg": 2 * err,
        "within_1deg_share": 0.5,
        "within_2deg_share": 1.0,
        "standoff_error_mm": 0.2,
        "operator_tracking_mps": 0.007,
        "follow_ratio": 0.9,
        "peak_linear_speed_mps": 0.05 + err / 100,
    }


def _runs() -> dict:
    law = {"scan": [_episode("sphere", 6.0, False), _episode("freeform", 1.0, True)]}
    ff = {"scan": [_episode("sphere", 0.4, True), _episode("freeform", 0.6, True)]}
    law["scan-r0.1"] = [_episode("cyl_concave", 10.0, False)]
    ff["scan-r0.1"] = [_episode("cyl_concave", 0.5, True)]
    return {"law": law, "curvature": ff}


def test_table_rows_are_means_per_policy_and_kind():
    rows = B.table(_runs(), by_kind=False).splitlines()
    scan_law = next(r for r in rows if r.startswith("| scan | law"))
    assert "| 1/2 | 3.50 | 7.00 | 50 % | 100 % | 0.20 | 7.0 | 0.90 | 0.110 |" in scan_law
    assert rows.index(scan_law) < rows.index(next(r for r in rows if "scan-r0.1" in r))
    by_kind = B.table(_runs(), by_kind=True)
    assert "| scan | sphere | curvature | 1 | 1/1 | 0.40 |" in by_kind


def test_load_and_figures(tmp_path):
    for name, eps in _runs()["law"].items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(
            json.dumps({"scenario": name, "episodes": eps})
        )
    assert set(B._load(tmp_path)) == {"scan", "scan-r0.1"}
    assert B.plot_speed(_runs(), tmp_path / "s.png").stat().st_size > 0
    assert B.plot_radius(_runs(), tmp_path / "r.png").stat().st_size > 0


def test_figures_already_there_are_not_replaced_without_overwrite(tmp_path, capsys):
    run = tmp_path / "law"
    for name, eps in _runs()["law"].items():
        (run / name).mkdir(parents=True)
        (run / name / "results.json").write_text(json.dumps({"scenario": name, "episodes": eps}))
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "error_vs_speed.png").write_bytes(b"shipped")
    assert B.main(["table", f"law={run}", "--out", str(docs)]) == 2
    assert "error_vs_speed.png already exists" in capsys.readouterr().err
    assert (docs / "error_vs_speed.png").read_bytes() == b"shipped"
    assert not (docs / "error_vs_radius.png").exists()
    assert B.main(["table", f"law={run}", "--out", str(docs), "--overwrite"]) == 0
    assert (docs / "error_vs_speed.png").read_bytes()[:4] == b"\x89PNG"
