"""The command line: JSON output against the elastica, exit codes, clean errors."""

import json
import os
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
    code = main(["solve", ROBOT, "--tip-force", str(P), "0", "0", "--json", "--nodes", "64",
                 "--no-stability"])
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
    R = np.asarray(out["backbone"]["rotation"])
    assert R.shape == (len(out["backbone"]["s"]), 3, 3)
    np.testing.assert_allclose(R[-1], out["tip_rotation"], atol=1e-12)
    np.testing.assert_allclose(R[0], np.eye(3), atol=1e-12)  # the clamped base
    robot = out["robot"]
    assert robot["type"] == "Rod" and robot["length"] == 0.5
    assert np.isclose(robot["bending_torsion_stiffness"][0], EI, rtol=1e-12)


def test_actuator_labels_name_units():
    from ctr_jax.robot_files import load_robot

    assert load_robot("table5_1").actuator_labels() == (
        [(f"alpha_{i}", "rad") for i in (1, 2, 3)] + [(f"beta_{i}", "m") for i in (1, 2, 3)])
    assert load_robot("tendon_prototype").actuator_labels()[5] == ("tension_6", "N")
    assert load_robot("planar_prototype").actuator_labels() == [("tau_1", "N*m"),
                                                                ("tau_2", "N*m")]
    assert load_robot("cantilever").actuator_labels() == []


def test_plot_is_written(tmp_path, capsys):
    png = tmp_path / "rod.png"
    assert main(["solve", ROBOT, "--tip-moment", "0", "0.1", "0", "--plot", str(png),
                 "--no-stability"]) == 0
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
    # Another demo into the same folder: no solving, a message that says what to do.
    assert main(["demo", "--out", str(tmp_path / "demo"), "--samples", "32", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds another demo run" in err and "samples: stored 48, now 32" in err
    assert "choose another folder (--out) or delete this one" in err
    with pytest.raises(SystemExit) as exit_info:  # argparse's own error
        main(["demo", "--out", str(tmp_path / "demo2"), "--samples", "0"])
    assert exit_info.value.code == 2
    assert "--samples: 0: must be a positive integer" in capsys.readouterr().err


def test_jacobian_command_prints_matrices(capsys):
    code = main(["jacobian", ROBOT, "--tip-force", "1e-6", "0", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["converged"]
    assert out["units"]["twist_rows"][3] == "w_x (rad)" and out["units"]["actuators"] == []
    assert out["units"]["wrench_columns"][5] == "L_z (N*m)"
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
            # `ctr_jax.jacobians` is the function; its module is private.
            "from ctr_jax import Jacobians\n"
            "import ctr_jax.sensing\n"
            "assert callable(ctr_jax.jacobians) and ctr_jax.jacobians.__name__ == 'jacobians'\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def _corpus(tmp):
    """Malformed command lines, each with a phrase its one-line message must hold. None
    of them may reach a solve (they all end before anything is compiled)."""
    (tmp / "latin1.toml").write_bytes(b'type = "rod"\n# caf\xe9\n')
    (tmp / "garbage.toml").write_bytes(bytes(range(200, 256)) * 4)
    (tmp / "afile").write_text("x")
    m = tmp / "m.csv"
    m.write_text("x,y,theta,q1,q2\n0.1,0.1,0.1,0,0\n")
    return [
        (["solve", str(tmp / "latin1.toml")], "not a text file in UTF-8 (byte 0xe9 on line 2)"),
        (["solve", str(tmp / "garbage.toml")], "not a text file in UTF-8"),
        (["solve", str(tmp)], "a folder, not a robot file"),
        (["solve", str(tmp / "missing.toml")], "no such file"),
        (["solve", ROBOT, "--nodes", "0"], "--nodes: 0: must be a positive integer"),
        (["solve", ROBOT, "--nodes", "-5"], "--nodes: -5: must be a positive integer"),
        (["solve", ROBOT, "--nodes", "many"], "'many' is not an integer"),
        (["solve", ROBOT, "--plot", str(tmp / "plot.txt")], "extension .txt"),
        (["solve", ROBOT, "--plot", str(tmp / "plotfile")], "no extension"),
        (["solve", ROBOT, "--plot", str(tmp / "nodir" / "p.png")], "does not exist"),
        (["solve", ROBOT, "--plot", str(tmp / "afile" / "p.png")], "does not exist"),
        (["solve", ROBOT, "--tension", "1"], "has no such actuation"),
        (["jacobian", ROBOT, "--fd-step", "0"], "--fd-step: 0.0: must be a positive number"),
        (["jacobian", ROBOT, "--fd-step", "nan"], "must be a positive number"),
        (["jacobian", ROBOT, "--nodes", "0"], "--nodes: 0: must be a positive integer"),
        (["jacobian", ROBOT, "--fd-scheme", "backward"], "invalid choice"),
        (["demo", "--samples", "-3", "--out", str(tmp / "d")], "must be a positive integer"),
        (["workspace", ROBOT, "-n", "10", "--out", str(tmp / "afile")],
         "cannot create the output folder"),
        (["workspace", ROBOT, "-n", "0", "--out", str(tmp / "w")], "must be a positive"),
        (["workspace", "tendon_prototype", "-n", "10", "--out", str(tmp / "wt")],
         "declares no actuation bounds"),
        (["sense", "planar_prototype", "--measurements", str(m), "--out",
          str(tmp / "nodir" / "e.csv")], "does not exist"),
        (["sense", "planar_prototype", "--measurements", str(tmp / "none.csv")], "none.csv"),
        (["track", "table5_1", "--out", str(tmp / "afile"), "--trajectory", "v_trace"],
         "cannot create the output folder"),
    ]


def test_malformed_inputs_end_in_one_line_and_status_2(tmp_path, capsys):
    corpus = _corpus(tmp_path)
    for argv, phrase in corpus:
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's errors
            code = e.code
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, f"{argv}: exit status {code}"
        assert err and "Traceback" not in "\n".join(err), f"{argv}: {err}"
        assert phrase in err[-1], f"{argv}: {err[-1]!r} lacks {phrase!r}"
        assert err[-1].startswith("ctr-jax"), f"{argv}: {err[-1]!r}"


def test_read_only_workspace_folder_is_refused_before_solving(tmp_path, monkeypatch):
    """A folder no file can be created in is refused before any solve, with resume or
    not (it was found only when the first chunk was written). The check is a real
    write (a permission check alone passes for root), simulated here."""
    from ctr_jax import _paths

    out = tmp_path / "run"
    out.mkdir()
    real = _paths.cannot_write
    monkeypatch.setattr(_paths, "cannot_write", lambda f: (
        "cannot be written (Read-only file system)" if f == out else real(f)))
    import ctr_jax.workspace._storage as storage
    from ctr_jax.workspace._executors.base import ChunkJob

    monkeypatch.setattr(storage, "cannot_write", _paths.cannot_write)
    monkeypatch.setattr(ChunkJob, "solve", lambda *a, **k: pytest.fail("solved first"))
    assert main(["workspace", ROBOT, "-n", "4", "--out", str(out), "--resume"]) == 2


def test_cannot_write_sees_a_real_failure(tmp_path):
    from ctr_jax._paths import cannot_write

    assert cannot_write(tmp_path) is None
    assert cannot_write(tmp_path / "none") == "does not exist"
    (tmp_path / "f").write_text("")
    assert cannot_write(tmp_path / "f") == "is a file, not a folder"
    if os.geteuid() != 0:  # root writes in a read-only folder
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        assert cannot_write(ro).startswith("cannot be written")


def test_robots_lists_every_builtin_without_jax():
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from ctr_jax.cli import main; main(['robots']);"
         " print('jax' in sys.modules)"], capture_output=True, text=True, timeout=120)
    lines = proc.stdout.strip().splitlines()
    from ctr_jax.robot_files import builtin_robots

    assert [line.split()[0] for line in lines[:-1]] == builtin_robots()
    assert "table5_1" in proc.stdout and "Dissertation Table 5.1" in proc.stdout
    assert lines[-1] == "False", "listing the robots imported JAX"


def test_check_validates_without_solving(tmp_path, capsys, monkeypatch):
    from ctr_jax._core import solve as solve_module

    monkeypatch.setattr(solve_module, "_solve", lambda *a, **k: pytest.fail("solved"))
    assert main(["check", "table5_1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "LoadedConcentricTubeRobot" and out["actuators"] == 6
    assert out["default_integrator"] == "32 RK4 steps per segment"
    bad = tmp_path / "bad.toml"
    bad.write_text('type = "rod"\n[rod]\nlength = -1.0\n')
    assert main(["check", str(bad)]) == 2
    assert "length = -1.0: must be positive" in capsys.readouterr().err


def test_grid_says_how_many_samples_it_has(tmp_path, capsys):
    code = main(["workspace", "planar_prototype", "--scheme", "grid", "--samples", "7",
                 "--out", str(tmp_path / "g"), "--quiet", "--no-plot"])
    out = capsys.readouterr().out
    assert code == 0
    assert "grid: 4 samples, not 7" in out and "2 per actuator (4)" in out
    assert "9 give 3 per actuator" in out


def test_plot_draws_markers_and_the_tip_force():
    """Base and tip markers in the legend, the tip force as a finite arrow in every view
    (on a concentric-tube robot, whose absent tube parts are NaN in the drawn layers:
    the arrow's length came out NaN from them once)."""
    from ctr_jax import Load, load_robot, solve
    from ctr_jax.plot import plot_solution

    robot = load_robot("table3_2")
    load = Load(tip_force=(0.05, 0.0, -0.05))
    sol = solve(robot, None, load)
    fig = plot_solution(robot, sol, load=load)
    arrows = [ln for ax in fig.axes for ln in ax.lines if ln.get_color() == "crimson"]
    assert len(arrows) == 4, "one arrow in the 3D view and in each projection"
    for ln in arrows:
        x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
        assert np.isfinite(x).all() and np.isfinite(y).all() and np.ptp(x) + np.ptp(y) > 0
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert {"base", "tip", "tip force 0.0707 N"} <= set(labels)
    assert "[" not in fig._suptitle.get_text(), "no NumPy array printing in the title"


def test_solve_reports_stability(capsys):
    """A straight cantilever compressed beyond Euler's load π²EI/4L² still solves, and
    the solve says it is unstable (two bending planes); below the load it is stable."""
    EI = 200e9 * np.pi * (2e-3) ** 4 / 64
    P = np.pi**2 * EI / (4 * 0.5**2)
    code = main(["solve", ROBOT, "--tip-force", "0", "0", str(-1.2 * P), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["converged"]
    assert out["stability"]["classification"] == "unstable"
    assert out["stability"]["index"] == 2
    assert main(["solve", ROBOT, "--tip-force", "0", "0", str(-0.8 * P)]) == 0
    assert "stability: stable" in capsys.readouterr().out
    assert main(["solve", ROBOT, "--no-stability", "--json"]) == 0
    assert "stability" not in json.loads(capsys.readouterr().out)
