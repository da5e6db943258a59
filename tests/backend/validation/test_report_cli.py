"""The CLI (run with progress, resume, report) and the self-contained HTML report."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import pytest

from backend.validation.cli import main
from backend.validation.runner import load_run

ARGS = [
    "--poses-deg", "0", "0",
    "--axes", "y",
    "--stiffness", "600", "1200", "2400",
    "--step-mm", "30", "--cycles", "1", "--settle-s", "0.05", "--sample-s", "0.01",
    "--speed-mm-s", "60",
]  # fmt: skip


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("run")
    assert main(["run", str(d), "--preset", "nonideal", "--no-progress", *ARGS]) == 0
    return d


def test_cli_run_stores_the_run_and_resumes(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meta, tests = load_run(run_dir)
    assert meta["status"] == "complete"
    assert len(tests) == 3
    assert meta["rig"]["description"] == "nonideal"
    assert meta["software"]["package"] == "0.1.0"
    assert main(["run", str(run_dir), "--no-progress"]) == 0  # resume: nothing left to do
    out = capsys.readouterr().out
    assert "skipped 3 test(s)" in out
    assert "wall time" in out
    assert "simulated time" in out


def test_report_is_self_contained_html_with_every_figure(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", str(run_dir), "--map-step-deg", "4"]) == 0
    assert "index.html" in capsys.readouterr().out
    page = (run_dir / "report" / "index.html").read_text()
    assert "<link" not in page
    assert "<script" not in page
    assert "http" not in page
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    # Figs. 9 and 13 (one pose, Y only), the workspace comparison, Figs. 2-5
    assert len(images) == 2 + 1 + 4
    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in images)
    for text in ("Table I", "t01_q0-0_y_k600", "hysteresis", "predicted", "pin_stiffness"):
        assert text in page
    files = {p.name for p in (run_dir / "report").glob("*.png")}
    assert {"fig09_force.png", "fig13_stiffness.png", "workspace_worst_error.png"} <= files
    assert {f"fig0{n}_ratio.png" for n in (2, 3, 4, 5)} <= files


def test_report_states_each_methods_criterion_the_noise_model_and_the_fig5_note(
    run_dir: Path,
) -> None:
    assert main(["report", str(run_dir), "--map-step-deg", "6"]) == 0
    page = (run_dir / "report" / "index.html").read_text()
    # paper's criterion is the mapper's exact prediction, not the designated stiffness
    assert page.count("+ within 2 % of the exact prediction</td>") == 3
    assert "the exact closed form itself gives +4.6 % at (30°, 30°) along Y" in page
    # the nonideal rig's sensor is noisy: the curvature is tested against that noise, stated
    assert "curvature against the sensor-noise model" in page
    assert re.search(r"a = -?[0-9.]+e-?[0-9]+ ± [0-9.]+e-?[0-9]+ \(t = -?[0-9]+;", page)
    assert "t of a" not in page
    assert "Fig. 5 and the paper's text" in page
    assert "θ1 ≈ 0" in page
    assert "carriage displacement along the tested axis" in page
    assert "endpoint displacement" not in page


@pytest.fixture(scope="module")
def ideal_run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("ideal")
    assert main(["run", str(d), "--preset", "ideal", "--no-progress", *ARGS]) == 0
    return d


def test_a_deterministic_run_gets_no_significance_statistic_and_no_negative_zero(
    ideal_run_dir: Path,
) -> None:
    assert main(["report", str(ideal_run_dir), "--map-step-deg", "6"]) == 0
    page = (ideal_run_dir / "report" / "index.html").read_text()
    assert "deterministic run: no noise to test against" in page
    assert "(t = " not in page
    # an ideal spring's loops are ~1e-6 mJ either way: shown as 0.00, never -0.00
    cells = re.findall(r"<td>(-?[0-9]+\.[0-9]{2})</td><td class=l>\+ within", page)
    assert cells
    assert all(c == "0.00" for c in cells)
    assert ">yes<" in page  # the ideal rig meets paper's criterion


def test_report_of_a_folder_without_a_run(tmp_path: Path) -> None:
    assert main(["report", str(tmp_path)]) == 2


def test_odd_pose_list_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        main(["run", str(tmp_path), "--poses-deg", "0"])
