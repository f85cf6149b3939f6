"""Start-up imports only what the command uses (issue 17: a small job must feel instant).

Each check runs the command in a fresh interpreter and lists ``sys.modules`` after it: the
libraries a command does not need (OpenCV, matplotlib, dask, the PDF writers, scipy's big
subpackages) take from a tenth to half a second each to import.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pikepdf
import pytest

from layered3d.commands import COMMANDS

ROOT = Path(__file__).resolve().parents[2]

#: Libraries no plain ``optimize`` run needs (a printer profile, --scheduler, another solver
#: or --baseline auto would bring some of them in). numba itself loads ``scipy.linalg``'s
#: BLAS bindings with its first kernel.
NOT_FOR_OPTIMIZE = ("matplotlib", "dask", "distributed", "reportlab", "pikepdf", "imageio",
                    "scipy.sparse", "scipy.optimize", "scipy.interpolate", "scipy.ndimage",
                    "pandas", "serial", "starlette", "uvicorn", "calibration", "hardware")


def _modules_after(argv: list[str], cwd: Path) -> set[str]:
    """The top-level names and subpackages in ``sys.modules`` after ``layered3d argv``."""
    code = ("import json, sys\nfrom layered3d.cli import main\n"
            "try:\n    rc = main(sys.argv[1:])\nexcept SystemExit as exc:\n    rc = exc.code\n"
            "sys.stdout.flush()\n"
            "print('\\nMODULES ' + json.dumps(sorted(sys.modules)), file=sys.stderr)\n"
            "sys.exit(rc)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code, *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [x for x in proc.stderr.splitlines() if x.startswith("MODULES ")][-1]
    return set(json.loads(line[len("MODULES "):]))


def _loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    return [n for n in names if n in modules]


def test_top_level_help_imports_no_command(tmp_path):
    mods = _modules_after(["--help"], tmp_path)
    assert not [m for m in mods if m.startswith("layered3d.commands.")]
    assert _loaded(mods, ("numpy", "numba", "cv2", "matplotlib", "scipy", "dask")) == []


def test_optimize_help_imports_no_image_plot_or_cluster_library(tmp_path):
    mods = _modules_after(["optimize", "--help"], tmp_path)
    assert _loaded(mods, ("cv2", "PIL", *NOT_FOR_OPTIMIZE)) == []
    # only the command asked for: no other command's module
    assert sorted(m for m in mods if m.startswith("layered3d.commands.")) == [
        "layered3d.commands.optimize_cmd"]


#: What no command's ``--help`` imports (llvmlite: numba's compiler, imported by numba alone):
#: the parsers need the options' choices and defaults, not the kernels, solvers, image, PDF
#: and plot libraries behind them (numba alone took 0.5 s; the fabrication and calibration
#: commands' parsers loaded it through the PDF writer's as-printed model).
NOT_FOR_HELP = ("numba", "llvmlite", "scipy", "cv2", "matplotlib", "PIL", "reportlab", "dask")
#: The modules behind those libraries, none of which a ``--help`` needs either.
NOT_FOR_HELP_MODULES = ("optimize.projectors", "optimize.solvers.registry", "layered3d.pipeline",
                        "optimize.as_printed", "fab.mask_pdf", "fab.target", "fab.profile_fit",
                        "calibration")


@pytest.mark.parametrize("command", list(COMMANDS))
def test_no_commands_help_imports_a_kernel_image_pdf_or_plot_library(tmp_path, command):
    mods = _modules_after([command, "--help"], tmp_path)
    assert _loaded(mods, NOT_FOR_HELP) == []
    assert not [m for m in mods if m.startswith(NOT_FOR_HELP_MODULES)]
    assert COMMANDS[command].module in mods  # (its parser was built)


def test_the_solving_commands_still_import_what_they_run(tmp_path):
    # the imports moved into the functions that run the command: a plan still plans
    mods = _modules_after(["-q", "plan", "sample:perspective-grey", "--grid", "3", "3",
                           "--resolution", "16", "--out", str(tmp_path / "p")], tmp_path)
    assert (tmp_path / "p" / "plan.json").is_file() and (tmp_path / "p" / "dof.png").is_file()
    assert {"numba", "layered3d.pipeline", "optimize.plan", "optimize.dof"} <= mods


def test_a_fab_command_still_imports_what_it_runs(tmp_path):
    # fab.fiducials loads OpenCV where it draws a marker: the target still has its markers
    mods = _modules_after(["-q", "target", "--printer", "generic-inkjet", "--out",
                           str(tmp_path / "t.pdf")], tmp_path)
    side = json.loads((tmp_path / "t.target.json").read_text())
    assert len(side["patches"]) == 4 * 21 and side["markers"]  # 4 wedges of 21 steps, ArUco
    with pikepdf.open(tmp_path / "t.pdf") as pdf:
        assert len(pdf.pages) == 1
    assert {"cv2", "fab.target", "fab.fiducials"} <= mods


def test_a_calibration_command_still_imports_what_it_runs(tmp_path):
    from calibration.charuco import BoardSpec, load_board

    mods = _modules_after(["-q", "charuco-board", "--out", str(tmp_path / "b.pdf"),
                           "--squares", "5", "4"], tmp_path)
    assert (tmp_path / "b.pdf").read_bytes()[:5] == b"%PDF-"
    assert load_board(tmp_path / "b.json") == BoardSpec(5, 4)
    assert {"cv2", "calibration.charuco"} <= mods


def test_info_imports_no_plot_pdf_cluster_or_solver_library(tmp_path):
    mods = _modules_after(["info", "sample:perspective-grey", "--grid", "3", "3"], tmp_path)
    assert _loaded(mods, ("matplotlib", "dask", "distributed", "reportlab", "pikepdf",
                          "scipy.sparse", "scipy.optimize", "scipy.interpolate")) == []


def test_a_small_optimize_run_imports_only_what_it_uses(tmp_path):
    out = tmp_path / "r"
    mods = _modules_after(["-q", "optimize", "sample:perspective-grey", "--grid", "3", "3",
                           "--resolution", "16", "--iterations", "2", "--out", str(out)],
                          tmp_path)
    assert (out / "report.html").is_file() and (out / "psnr_time.png").is_file()
    assert _loaded(mods, NOT_FOR_OPTIMIZE) == []
    assert "cv2" in mods  # the PNGs: the check above sees what was really imported


def test_a_solver_that_uses_scipy_still_finds_it(tmp_path):
    # the lazy imports are where the code runs: lsq (scipy's lsq_linear) works from the CLI
    out = tmp_path / "r"
    mods = _modules_after(["-q", "optimize", "sample:perspective-grey", "--grid", "2", "2",
                           "--resolution", "8", "--layers", "2", "--solver", "lsq",
                           "--out", str(out)], tmp_path)
    assert "scipy.optimize" in mods and (out / "layers.npz").is_file()


def test_the_help_lists_every_command_as_its_module_registers_it():
    from layered3d.cli import build_parser, command_parser
    from layered3d.commands import COMMANDS

    def helps(parser) -> dict[str, str]:
        sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        return {a.dest: a.help for a in sub._choices_actions}

    full, bare = build_parser(), build_parser(only="")
    assert helps(bare) == helps(full) == {name: c.help for name, c in COMMANDS.items()}
    assert list(helps(full)) == list(COMMANDS)
    # only= builds that command's options alone, the others are names with their help
    one = build_parser(only="info")
    assert any("--json" in a.option_strings for a in command_parser(one, "info")._actions)
    assert not any("--iterations" in a.option_strings
                   for a in command_parser(one, "optimize")._actions)


def test_the_command_line_exits_quickly_and_still_runs_exit_handlers(tmp_path):
    # main() as the process's command freezes the collector's objects (no walk over them
    # at exit); a caller passing argv keeps its collector; exit handlers still run
    code = ("import atexit, gc, sys, weakref\nfrom layered3d.cli import main\n"
            "class Cycle:\n    pass\n"
            "c = Cycle()\nc.me = c\nweakref.finalize(c, print, 'finalized', flush=True)\n"
            "atexit.register(print, 'atexit ran', flush=True)\n"
            "argv = ['info', 'sample:perspective-grey', '--grid', '2', '2', '--no-stats']\n"
            "assert main(argv) == 0 and gc.get_freeze_count() == 0\n"
            "sys.argv = ['layered3d', *argv]\nrc = main()\n"
            "print('frozen', gc.get_freeze_count() > 0, flush=True)\nsys.exit(rc or 3)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert proc.returncode == 3, proc.stderr[-2000:]  # main() returned 0, then exit(3)
    tail = proc.stdout.splitlines()[-3:]
    assert tail == ["frozen True", "atexit ran", "finalized"]
