"""The result tab's live display preview in a real browser (WebGL2 on swiftshader).

Each case solves a small result with ``layered3d optimize``, opens it in the page, sets the
eye (typed, dragged, arrow keys), reads the float framebuffer back and compares it with
``layered3d simulate RESULT --camera Y,X`` (as printed) for the same viewpoint: ≥ 40 dB PSNR,
on air (perspective), a refracting glass stack (perspective) and a glass stack seen obliquely.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from layered3d.cli import main
from layered3d.commands.simulate_cmd import result_print_model
from optimize.as_printed import simulate_as_printed
from optimize.colour import srgb_to_linear
from optimize.lightfield import ObliqueGeometry
from optimize.metrics import psnr
from optimize.resultdir import read_result

#: The acceptance bound of issue 14.
MIN_PSNR_DB = 40.0

CASES = {  # result name: the optimize command line after the input
    "grey": ["sample:perspective-grey", "--grid", "3", "3", "--resolution", "32"],
    "glass": ["sample:glass", "--grid", "3", "3", "--resolution", "32"],
    "oblique": ["sample:glass-oblique", "--grid", "3", "3", "--resolution", "32"],
    "inkjet": ["sample:perspective-grey", "--grid", "3", "3", "--resolution", "32",
               "--printer", "{inkjet}"],
}


def coarse_inkjet(folder: Path) -> Path:
    """The built-in generic inkjet at 150 dpi: the same ink spread (1 printer px) and tone curve
    on a print raster 16× smaller than 600 dpi's, so the preview and simulate take seconds."""
    import fab

    text = (Path(fab.__file__).parent / "profiles" / "generic_inkjet.toml").read_text()
    assert "dpi = 600.0" in text
    path = folder / "inkjet_150dpi.toml"
    path.write_text(text.replace("dpi = 600.0", "dpi = 150.0")
                    .replace('name = "generic-inkjet"', 'name = "generic-inkjet-150dpi"'))
    return path


@pytest.fixture(scope="module")
def results(workbench) -> dict[str, Path]:
    """The cases' results, solved into the workspace as ``layered3d optimize`` writes them."""
    out = {}
    profile = coarse_inkjet(workbench.workspace)
    for name, argv in CASES.items():
        folder = workbench.workspace / "results" / name
        argv = [a.format(inkjet=profile) for a in argv]
        assert main(["optimize", *argv, "--iterations", "3", "--out", str(folder)]) == 0
        out[name] = folder
    return out


def open_result(page, name: str) -> None:
    page.click("#tabs button[data-tab=result]")
    page.click(f"#result-list a:text-is('{name}')")
    page.wait_for_function("n => { const h = document.getElementById('preview-host');"
                           " return h.dataset.result === n && h.dataset.state === 'full'; }",
                           arg=name, timeout=60_000)


def wait_full(page, y: float, x: float) -> None:
    page.wait_for_function(
        "([y, x]) => { const h = document.getElementById('preview-host');"
        " if (h.dataset.state !== 'full' || !h.dataset.eye) return false;"
        " const [a, b] = h.dataset.eye.split(',').map(Number);"
        " return Math.abs(a - y) < 1e-6 && Math.abs(b - x) < 1e-6; }", arg=[y, x], timeout=60_000)


def type_eye(page, y: float, x: float) -> None:
    page.fill("#preview-y", str(y))
    page.fill("#preview-x", str(x))
    page.press("#preview-x", "Enter")
    wait_full(page, y, x)


def eye(page) -> tuple[float, float]:
    y, x = page.evaluate("layered3dPreview.state().eye")
    return float(y), float(x)


def canvas_linear(page) -> np.ndarray:
    """The last frame, linear, ``(S, T, C)``."""
    r = page.evaluate("layered3dPreview.read()")
    assert r["linear"] == "float32", "the float framebuffer (EXT_color_buffer_float) is missing"
    return np.asarray(r["data"], dtype=np.float32).reshape(r["height"], r["width"], r["channels"])


def simulated(folder: Path, y: float, x: float, tmp: Path) -> np.ndarray:
    """``layered3d simulate folder --camera y,x`` read back as linear ``(S, T, C)``."""
    out = tmp / f"sim_{folder.name}_{y}_{x}"
    assert main(["simulate", str(folder), "--views", "0,0", f"--camera={y},{x}",
                 "--out", str(out)]) == 0
    png = cv2.imread(str(out / "camera_00.png"), cv2.IMREAD_UNCHANGED)
    png = png[..., None] if png.ndim == 2 else png[..., ::-1]
    assert json.loads((out / "simulate.json").read_text())["cameras"]["camera_00.png"]["y"] == y
    return srgb_to_linear(png / 255.0)


def library_view(folder: Path, y: float, x: float) -> np.ndarray:
    """The same view in float from the library simulate uses (no 8-bit PNG in between)."""
    stored = read_result(folder)
    g = stored.geometry
    geo = (replace(g, angle_y_deg=(y,), angle_x_deg=(x,)) if isinstance(g, ObliqueGeometry)
           else replace(g, camera_y_mm=(y,), camera_x_mm=(x,)))
    model, _ = result_print_model(stored, stored.display, stored.record.view_samples or 4)
    lf = simulate_as_printed(stored.display, stored.transmittance, geo, (1, 1), stored.resolution,
                             model)
    return lf.data[0, 0]


def check_view(page, folder: Path, y: float, x: float, tmp: Path, record: dict) -> float:
    shown = canvas_linear(page)
    cli = simulated(folder, y, x, tmp)
    lib = library_view(folder, y, x)
    assert shown.shape == lib.shape
    db_cli = psnr(shown, cli)
    db_lib = psnr(shown, lib)
    record[f"{folder.name} eye {y:g},{x:g}"] = {"vs_simulate_png_db": round(db_cli, 2),
                                              "vs_float_db": round(db_lib, 2)}
    assert db_cli >= MIN_PSNR_DB, (folder.name, y, x, db_cli)
    assert db_lib >= MIN_PSNR_DB, (folder.name, y, x, db_lib)
    return db_lib


@pytest.fixture(scope="module")
def psnr_record() -> dict:
    rec: dict = {}
    yield rec
    (Path(__file__).parent / "screenshots").mkdir(exist_ok=True)
    (Path(__file__).parent / "screenshots" / "preview_psnr.json").write_text(json.dumps(rec, indent=1))


def test_preview_matches_simulate_and_follows_the_eye(page, results, tmp_path, psnr_record):
    folder = results["grey"]
    open_result(page, "grey")
    state = page.evaluate("layered3dPreview.state()")
    assert state["rays"] == 16 and state["floatTarget"]
    assert page.inner_text("#preview-numbers").count("dB") >= 4
    # a typed viewpoint off the grid
    type_eye(page, 7.5, -14.0)
    first = canvas_linear(page)
    check_view(page, folder, 7.5, -14.0, tmp_path, psnr_record)
    assert page.get_attribute("#preview-host", "data-view") == "1,0"  # nearest view: row 1, col 0
    assert (page.get_attribute("#preview-input", "src") or "").endswith("/api/preview/grey/input/1/0")
    page.wait_for_function("document.getElementById('preview-input').naturalWidth === 32")
    page.wait_for_function("document.getElementById('preview-error').naturalWidth === 32")
    # drag right and down: the eye follows the mouse
    box = page.locator("#preview-canvas").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 60, cy + 30, steps=6)
    page.mouse.up()
    y, x = eye(page)
    assert x > -14.0 + 5 and y > 7.5 + 2, (y, x)
    wait_full(page, y, x)
    dragged = canvas_linear(page)
    assert np.abs(dragged - first).mean() > 1e-3  # the picture changed
    check_view(page, folder, y, x, tmp_path, psnr_record)
    # arrow keys: a quarter of the view spacing (25 mm / 4), Shift a whole one
    page.focus("#preview-canvas")
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Shift+ArrowUp")
    y2, x2 = eye(page)
    assert x2 == pytest.approx(x - 6.25, abs=1e-3) and y2 == pytest.approx(y - 25, abs=1e-3)
    wait_full(page, y2, x2)
    check_view(page, folder, y2, x2, tmp_path, psnr_record)
    page.locator("#preview-host").screenshot(path=str(Path(__file__).parent / "screenshots" /
                                                      "preview_grey.png"))


@pytest.mark.parametrize("name,eyes", [("glass", [(0.0, 0.0), (-9.0, 14.0)]),
                                       ("oblique", [(3.0, -4.5), (-6.0, 8.0)]),
                                       ("inkjet", [(-4.0, 10.0)])])
def test_preview_through_glass_and_ink(page, results, tmp_path, psnr_record, name, eyes):
    """Glass (perspective and oblique): exact refraction; inkjet: the ink-spread raster of a
    printer profile, read bilinearly (linear float textures, or bilinear in the shader)."""
    folder = results[name]
    open_result(page, name)
    model = page.evaluate(f"fetch('/api/preview/{name}').then(r => r.json())")
    if name == "inkjet":
        assert model["printed"]["interpolation"] == "bilinear"
        assert model["printed"]["oversample"] > 1 and "ink spread" in model["printed"]["description"]
    else:
        assert model["display"]["refracting"] and model["display"]["slabs"]
    for n, (y, x) in enumerate(eyes):
        page.evaluate("n => layered3dPreview.strips(n)", 1 + 4 * n)  # one draw, then 5 strips
        type_eye(page, y, x)
        assert ("in 5 strips" in page.inner_text("#preview-info")) == (n == 1)
        check_view(page, folder, y, x, tmp_path, psnr_record)
    page.locator("#preview-host").screenshot(path=str(Path(__file__).parent / "screenshots" /
                                                      f"preview_{name}.png"))


def test_preview_api_refuses_bad_names(workbench, results):
    with httpx.Client(base_url=workbench.url, headers={"X-Workbench-Token": workbench.token},
                      timeout=60) as c:
        r = c.get("/api/preview/grey/layers")
        stored = read_result(results["grey"])
        assert len(r.content) == stored.transmittance.size * 4
        assert np.allclose(np.frombuffer(r.content, "<f4").reshape(stored.transmittance.shape),
                           -np.log(stored.transmittance), atol=1e-6)
        assert c.get("/api/preview/nothing").status_code == 404
        assert c.get("/api/preview/..%2F..%2Fetc").status_code in (400, 404)
        bad = c.get("/api/preview/grey/input/9/0")
        assert bad.status_code == 404 and "outside" in bad.json()["error"]
        assert c.get("/api/preview/grey/input/1/1").headers["content-type"] == "image/png"
        # a result folder without its input views: the input is loaded again, as simulate does
        bare = workbench.workspace / "results" / "grey-bare"
        shutil.copytree(results["grey"], bare)
        for png in (bare / "views").glob("input_*.png"):
            png.unlink()
        r = c.get("/api/preview/grey-bare/input/2/1")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        again = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
        kept = cv2.imread(str(results["grey"] / "views" / "input_r02_c01.png"), cv2.IMREAD_UNCHANGED)
        assert again.shape == kept.shape and np.array_equal(again, kept)


def test_preview_without_float_extensions(browser, workbench, results, tmp_path, psnr_record):
    """A browser without OES_texture_float_linear and EXT_color_buffer_float: bilinear in the
    shader, sRGB straight into the 8-bit canvas; still ≥ 40 dB against simulate."""
    context = browser.new_context(viewport={"width": 1500, "height": 1000})
    context.add_init_script("""(() => { const get = WebGL2RenderingContext.prototype.getExtension;
        WebGL2RenderingContext.prototype.getExtension = function (name) {
          return ["OES_texture_float_linear", "EXT_color_buffer_float"].includes(name) ? null
                 : get.call(this, name); }; })();""")
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        page.goto(workbench.address("/"))
        open_result(page, "inkjet")
        state = page.evaluate("layered3dPreview.state()")
        assert not state["floatTarget"] and "in the shader" in state["filtering"]
        type_eye(page, 5.0, -8.0)
        r = page.evaluate("layered3dPreview.read()")
        assert r["linear"] == "from 8-bit sRGB"
        shown = np.asarray(r["data"], dtype=np.float32).reshape(r["height"], r["width"], r["channels"])
        db = psnr(shown, library_view(results["inkjet"], 5.0, -8.0))
        psnr_record["inkjet eye 5,-8 (no float extensions, 8-bit canvas)"] = {"vs_float_db": round(db, 2)}
        assert db >= MIN_PSNR_DB
    finally:
        context.close()
    assert not errors, errors
