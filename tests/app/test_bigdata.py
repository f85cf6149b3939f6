"""Light fields larger than memory: streamed from a ``.npy``, tiled by the budget, written view
by view; the same layers on a dask LocalCluster (issue 17)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from layered3d.errors import UsageError
from layered3d.pipeline import SolveSettings, plan_for, run_optimize
from layered3d.planning import local_workers, tile_executor
from layered3d.spec import TilingSpec
from optimize.formats import open_light_field
from optimize.lightfield import LightField
from optimize.plan import STREAMED_RUNTIME_BYTES
from optimize.rays import ray_layout
from optimize.scenes import sample_scene
from optimize.solvers.sart import sart
from optimize.streamed import StreamedLightField, window_reader
from optimize.tiling import TileGrid, solve_tiled

ROOT = Path(__file__).resolve().parents[2]


def write_npy(path: Path, views: int, size: int, upsample: int = 1) -> tuple[LightField, object]:
    """The RGB sample scene as ``path`` (.npy, written view by view) with its sidecar; returns
    the in-memory light field and the scene's display (layers as large as the views)."""
    sc = sample_scene("perspective-rgb", (views, views), (size, size))
    data = sc.light_field.data
    if upsample > 1:
        data = np.repeat(np.repeat(data, upsample, axis=2), upsample, axis=3)
    shape = data.shape
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False,
                                                  "shape": shape})
        for i in range(views):
            fh.write(np.ascontiguousarray(data[i]).tobytes())
    path.with_suffix(".json").write_text(json.dumps({
        "layered3d_light_field": 1, "shape": list(shape),
        "geometry": sc.light_field.geometry.to_dict()}))
    display = dataclasses.replace(sc.display, rows=shape[2], cols=shape[3])
    return LightField(data, sc.light_field.geometry, name=str(path)), display


def streamed(path: Path) -> StreamedLightField:
    lazy = open_light_field(path)
    geometry = lazy.geometry()
    assert geometry is not None
    return StreamedLightField(lazy, geometry)


SETTINGS = SolveSettings(iterations=4, print_model="off")


def test_streamed_output_stage_writes_what_the_in_memory_one_writes(tmp_path):
    lf, display = write_npy(tmp_path / "lf.npy", 5, 48)
    disk = streamed(tmp_path / "lf.npy")
    assert disk.shape == lf.data.shape and disk.nbytes == lf.nbytes
    plan = plan_for(lf, display, SETTINGS, tile_px=32)
    assert plan.grid is not None and plan.grid.counts == (2, 2)
    # the streamed plan renders 2 views of a row at a time: blocks, bands, the file's views
    disk_plan = dataclasses.replace(plan_for(disk, display, SETTINGS, tile_px=32), output_views=2)
    assert disk_plan.grid == plan.grid
    a = run_optimize(lf, display, SETTINGS, tmp_path / "mem", scene="s", input_desc="s", plan=plan)
    b = run_optimize(disk, display, SETTINGS, tmp_path / "disk", scene="s", input_desc="s",
                     plan=disk_plan)
    for key in ("psnr_as_printed_db", "psnr_model_db", "psnr_as_printed_srgb_db"):
        assert b[key] == pytest.approx(a[key], abs=1e-9)
    for key in ("per_view_psnr_as_printed_db", "per_view_psnr_model_db",
                "per_view_psnr_as_printed_srgb_db"):
        assert np.allclose(b[key], a[key], atol=1e-3)
    with np.load(tmp_path / "mem" / "layers.npz") as m, np.load(tmp_path / "disk" / "layers.npz") as d:
        assert np.array_equal(m["transmittance"], d["transmittance"])
    mem_views = sorted(p.name for p in (tmp_path / "mem" / "views").glob("*_r*_c*.png"))
    assert mem_views == sorted(p.name for p in (tmp_path / "disk" / "views").glob("*_r*_c*.png"))
    assert any(n.startswith("input_") for n in mem_views)
    for name in mem_views:
        assert (tmp_path / "mem" / "views" / name).read_bytes() == \
            (tmp_path / "disk" / "views" / name).read_bytes(), name
    h_mem = (tmp_path / "mem" / "history.csv").read_text().splitlines()
    h_disk = (tmp_path / "disk" / "history.csv").read_text().splitlines()
    assert h_mem[1].split(",")[2:4] == pytest.approx(h_disk[1].split(",")[2:4])  # clear layers


def test_streamed_plan_keeps_room_for_the_layers_and_the_output_stage():
    sc = sample_scene("perspective-rgb", (5, 5), (64, 64))
    lf = sc.light_field
    mem = plan_for(lf, sc.display, SETTINGS)
    assert mem.grid is None and mem.output_views is None
    lazy = open_light_field_memory(lf)
    budget = STREAMED_RUNTIME_BYTES + 6 * 2**20
    plan = plan_for(StreamedLightField(lazy, lf.geometry), sc.display, SETTINGS,
                    memory_budget=budget + _rss())
    assert plan.grid is not None  # 6 MB free: the 9.8 MB light field is tiled
    assert plan.output_views is not None and 1 <= plan.output_views <= 5
    assert plan.estimated_peak_bytes <= plan.memory_budget_bytes
    names = [d.name for d in plan.decisions]
    assert "output stage" in names
    with pytest.raises(ValueError, match="held already"):
        plan_for(StreamedLightField(lazy, lf.geometry), sc.display, SETTINGS,
                 memory_budget=_rss() + 2**20)


def open_light_field_memory(lf: LightField):
    from optimize.formats.arrays import ArraySource
    from optimize.formats.lazy import LazyLightField

    return LazyLightField(ArraySource(lf.data, "mem"), name="mem", format="array")


def _rss() -> int:
    from optimize.memory import resident_memory

    return resident_memory()


MEMORY_CHILD = textwrap.dedent(r"""
    import json, sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[1])
    from layered3d.pipeline import SolveSettings, plan_for, run_optimize
    from optimize.formats import open_light_field
    from optimize.memory import resident_memory
    from optimize.plan import STREAMED_RUNTIME_BYTES
    from optimize.streamed import StreamedLightField
    from optimize.display import Display

    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024

    def job(path, out, budget=None, view_samples=1):
        from optimize.as_printed import PrintModel
        lazy = open_light_field(path)
        lf = StreamedLightField(lazy, lazy.geometry())
        s = lf.resolution[0]
        display = Display(layers=5, rows=s, cols=s, height_mm=60.0, width_mm=60.0,
                          thickness_mm=12.0, min_transmission=0.01)
        settings = SolveSettings(iterations=1, print_model="off")
        plan = plan_for(lf, display, settings, memory_budget=budget)
        run_optimize(lf, display, settings, out, scene="s", input_desc="s", plan=plan,
                     print_model=PrintModel(view_samples))
        return plan

    from optimize.formats.arrays import NpyFileSource
    largest = [0]
    read = NpyFileSource.read
    def counted(self, *args):
        out = read(self, *args)
        largest[0] = max(largest[0], out.nbytes)
        return out
    NpyFileSource.read = counted

    small, big, out = sys.argv[2], sys.argv[3], Path(sys.argv[4])
    job(small, out / "warm")  # kernels, plots, PNG writers: loaded before measuring
    largest[0] = 0
    with open("/proc/self/clear_refs", "w") as f:  # reset the peak (VmHWM) to the RSS now
        f.write("5")
    base = resident_memory()
    budget = base + STREAMED_RUNTIME_BYTES + int(sys.argv[5]) * 2**20
    plan = job(big, out / "big", budget)
    print(json.dumps({"base": base, "budget": budget, "peak": status("VmHWM"),
                      "largest_read": largest[0],
                      "tiles": None if plan.grid is None else plan.grid.counts,
                      "estimated": plan.estimated_peak_bytes}))
""")


def test_a_light_field_larger_than_the_budget_solves_with_bounded_memory(tmp_path):
    """In a fresh process: the peak resident memory of a streamed, tiled solve, its output
    stage and its report stays within the budget, and no read takes more than a small part
    of the light field."""
    write_npy(tmp_path / "small.npy", 3, 32)
    lf, _display = write_npy(tmp_path / "big.npy", 9, 96, upsample=4)  # 9×9 × 384² RGB
    free_mb = 64
    child = subprocess.run(
        [sys.executable, "-c", MEMORY_CHILD, str(ROOT), str(tmp_path / "small.npy"),
         str(tmp_path / "big.npy"), str(tmp_path), str(free_mb)],
        capture_output=True, text=True, timeout=600)
    assert child.returncode == 0, child.stderr[-3000:]
    r = json.loads(child.stdout.strip().splitlines()[-1])
    assert r["tiles"] is not None and r["tiles"][0] * r["tiles"][1] > 1
    assert lf.nbytes > 2 * free_mb * 2**20  # the light field is over twice the free budget
    assert r["estimated"] <= r["budget"], r
    assert r["peak"] <= r["budget"], r
    assert 0 < r["largest_read"] < lf.nbytes / 8, r  # never whole in memory: windows, views
    metrics = json.loads((tmp_path / "big" / "metrics.json").read_text())
    assert len(metrics["tiles"]) == r["tiles"][0] * r["tiles"][1]
    assert metrics["psnr_as_printed_db"] > 15


def test_tiles_on_a_local_cluster_give_the_in_process_layers(tmp_path):
    _lf, display = write_npy(tmp_path / "lf.npy", 3, 32)
    disk = streamed(tmp_path / "lf.npy")
    layout = ray_layout(disk.geometry, display, disk.views, disk.resolution, "bilinear")
    grid = TileGrid((display.rows, display.cols), (20, 20), (10, 10))
    here = solve_tiled(layout, window_reader(disk), 3, grid, sart)
    with tile_executor(1, "local:2") as (executor, in_flight):
        assert in_flight == 2
        there = solve_tiled(layout, window_reader(disk), 3, grid, sart, executor=executor,
                            send_reader=True)
    assert np.max(np.abs(there.absorbance - here.absorbance)) <= 1e-6
    assert [t["index"] for t in there.tiles] == [t["index"] for t in here.tiles]
    assert all(t["worker"] and t["seconds"] > 0 for t in there.tiles)
    assert {t["worker"] for t in there.tiles}.isdisjoint({t["worker"] for t in here.tiles})


def test_local_scheduler_option():
    assert local_workers("local", 1) == 2 and local_workers("local:3") == 3
    assert local_workers("tcp://127.0.0.1:8786") is None
    with pytest.raises(UsageError, match="worker count"):
        TilingSpec(scheduler="local:0")


def test_open_input_streams_a_large_array_and_reads_small_ones(tmp_path):
    from layered3d.options import open_input
    from layered3d.spec import DisplaySpec, InputSpec

    lf, _display = write_npy(tmp_path / "lf.npy", 3, 32)
    spec, disp = InputSpec(source=str(tmp_path / "lf.npy")), DisplaySpec(layer_size_mm=(60.0, 60.0))
    loaded = open_input(spec, disp, stream_over=lf.nbytes - 1)
    assert isinstance(loaded.light_field, StreamedLightField)
    assert any("never whole" in n for n in loaded.notes)
    assert np.array_equal(loaded.light_field.views_block(1, [0, 2]), lf.data[1, [0, 2]])
    assert isinstance(open_input(spec, disp, stream_over=lf.nbytes).light_field, LightField)
