"""The command line: JSON output against the elastica, exit codes, clean errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
from elastica import cantilever_tip

from ctr_jax.cli import main

ROBOT = "robots/cantilever.toml"


def run(*args):
    return subprocess.run([sys.executable, "-m", "ctr_jax", *args], capture_output=True,
                          text=True, timeout=300)


def test_solve_json_matches_the_elastica(capsys):
    EI = 200e9 * np.pi * (2e-3) ** 4 / 64
    L, alpha = 0.5, 2.0
    P = alpha * EI / L**2
    code = main(["solve", ROBOT, "--tip-force", str(P), "0", "0", "--json", "--nodes", "64"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in ["converged", "residual_norm", "iterations", "tip_position", "tip_rotation",
                "backbone"]:
        assert key in out, key
    x, z, _ = cantilever_tip(alpha)
    assert np.isclose(out["tip_position"][0], x * L, rtol=1e-6)
    assert np.isclose(out["tip_position"][2], z * L, rtol=1e-6)
    assert np.asarray(out["tip_rotation"]).shape == (3, 3)
    assert len(out["backbone"]["s"]) == len(out["backbone"]["position"])


def test_plot_is_written(tmp_path, capsys):
    png = tmp_path / "rod.png"
    assert main(["solve", ROBOT, "--tip-moment", "0", "0.1", "0", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000


def test_non_convergence_exits_1_without_a_shape(tmp_path, capsys, monkeypatch):
    import ctr_jax

    real = ctr_jax.solve

    def failing(*args, **kwargs):
        kwargs["newton"] = ctr_jax.Newton(max_steps=1, continuation=False)
        return real(*args, **kwargs)

    monkeypatch.setattr(ctr_jax, "solve", failing)
    code = main(["solve", ROBOT, "--tip-force", "80", "0", "0", "--json"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert code == 1 and out["converged"] is False
    assert "tip_position" not in out and "backbone" not in out
    assert "did not converge" in captured.err


def test_help_version_and_bad_input_exit_codes(tmp_path):
    assert run("--help").returncode == 0
    version = run("--version")
    assert version.returncode == 0 and version.stdout.startswith("ctr-jax ")
    bad = tmp_path / "bad.toml"
    bad.write_text('type = "rod"\n[rod]\nlength = -1\n')
    result = run("solve", str(bad))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().count("\n") == 0, "one line"
    assert "length = -1.0: must be positive" in result.stderr
    missing = run("solve", str(tmp_path / "none.toml"))
    assert missing.returncode == 2 and "no such file" in missing.stderr


@pytest.mark.parametrize("flag", [["--alpha", "10"], ["--tension", "1"]])
def test_actuation_flags_a_rod_does_not_take(flag, capsys):
    assert main(["solve", ROBOT, *flag]) == 2
    assert "has no such actuation" in capsys.readouterr().err


def test_demo_writes_its_plot(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--samples", "48", "--quiet"]) == 0
    assert (tmp_path / "demo" / "workspace.png").stat().st_size > 10_000
    assert "Table 5.1" in capsys.readouterr().out
    assert main(["demo", "--out", str(tmp_path / "demo2"), "--samples", "0"]) == 2


def test_jacobian_command_prints_matrices(capsys):
    code = main(["jacobian", ROBOT, "--tip-force", "1e-6", "0", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["converged"]
    Cb = np.asarray(out["body_compliance"], dtype=float)
    Cs = np.asarray(out["spatial_compliance"], dtype=float)
    assert Cb.shape == Cs.shape == (6, 6)
    # Near the straight shape: tip displacement L^3/3EI and rotation L^2/2EI per unit
    # force (body twist), and the spatial twist's linear part dp - w x p = -L^3/6EI.
    EI, L = 200e9 * np.pi * (2e-3) ** 4 / 64, 0.5
    assert np.isclose(Cb[0, 0], L**3 / (3 * EI), rtol=1e-4)
    assert np.isclose(Cb[4, 0], L**2 / (2 * EI), rtol=1e-4)
    assert np.isclose(Cs[0, 0], -(L**3) / (6 * EI), rtol=1e-4)


def test_track_writes_trace_summary_and_plot(tmp_path, capsys):
    """`ctr-jax track` on the planar robot with the built-in V (offsets from the
    initial tip): the files, their columns, and errors for a bad trajectory file."""
    import csv

    out = tmp_path / "trk"
    code = main(["track", "planar_prototype", "--trajectory", "v_trace", "--position-only",
                 "--out", str(out), "--animate"])
    assert code == 0
    with open(out / "trace.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 91
    assert {"q1", "q2", "px", "command_px", "position_error_mm", "snapped"} <= set(rows[0])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["poses"] == 91 and summary["not_converged"] == 0
    # The command starts at the initial tip (an offset of zero).
    assert float(rows[0]["command_px"]) == pytest.approx(0.242, abs=1e-9)
    assert (out / "track.png").stat().st_size > 0
    assert (out / "track.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    capsys.readouterr()
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    assert main(["track", "planar_prototype", "--trajectory", str(bad), "--out",
                 str(out)]) == 2
    assert "needs columns px, py, pz" in capsys.readouterr().err
    bad.write_text("px,py,pz,r11\n0,0,0,1\n")
    assert main(["track", "planar_prototype", "--trajectory", str(bad), "--out",
                 str(out)]) == 2
    assert "rotation columns incomplete" in capsys.readouterr().err
    assert main(["track", "cantilever", "--trajectory", "v_trace", "--out", str(out)]) == 2
    assert "no actuators" in capsys.readouterr().err


def test_help_does_not_import_jax():
    """`import ctr_jax` and `ctr-jax --help` stay light: the public names are imported
    on first use."""
    code = ("import sys, ctr_jax, ctr_jax.cli as c\n"
            "c.build_parser()\n"
            "assert 'jax' not in sys.modules, 'jax imported'\n"
            "assert ctr_jax.Load.__name__ == 'Load' and 'jax' in sys.modules\n"
            "assert 'solve' in dir(ctr_jax)\n"
            # The function keeps its name after its submodule is imported.
            "from ctr_jax.jacobians import Jacobians\n"
            "import ctr_jax.sensing\n"
            "assert callable(ctr_jax.jacobians) and ctr_jax.jacobians.__name__ == 'jacobians'\n")
    subprocess.run([sys.executable, "-c", code], check=True)
