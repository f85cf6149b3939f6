"""The HTML report of a result directory: input vs simulated views, error maps, layers, plots."""

from __future__ import annotations

import html
from collections.abc import Mapping
from concurrent.futures import Executor, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from layered3d import images
from optimize.atomic import write_text
from optimize.display import Display
from optimize.lightfield import geometry_text
from optimize.solvers.base import HistoryEntry


def iteration_ticks(history: list[HistoryEntry], most: int = 8) -> tuple[list[float], list[str]]:
    """Ticks of the PSNR plot's iteration axis: up to ``most`` iterations of ``history`` at a
    round step (1, 2, 5, 10, …; the first and last always), each placed at the wall time it
    was recorded.

    Returns
    -------
    positions, labels
        Wall seconds and iteration numbers as text, in history order.
    """
    if not history:
        return [], []
    first, last = history[0].iteration, history[-1].iteration
    span = max(last - first, 1)
    step = next(s for s in (m * 10**e for e in range(12) for m in (1, 2, 5))
                if span / s <= most - 1)
    chosen = [h for h in history
              if h.iteration in (first, last) or (h.iteration % step == 0 and
                                                 last - h.iteration >= step / 2)]
    return [h.seconds for h in chosen], [str(h.iteration) for h in chosen]


def _plot_history(path: Path, history: list[HistoryEntry], as_printed_db: float | None = None) -> None:
    from layered3d import rasterplot  # here: Pillow is imported by the commands that draw

    rasterplot.plot_history(path, [h.seconds for h in history], [h.psnr_db for h in history],
                            iteration_ticks(history), as_printed_db)


def _plot_view_psnr(path: Path, per_view: list[list[float]]) -> None:
    from layered3d import rasterplot

    rasterplot.plot_view_psnr(path, per_view)


def _parallax_html(parallax: Path | None, parallax_input: Path | None) -> str:
    if parallax is None:
        return ""
    beside = ("" if parallax_input is None else
              "<figure><img src='views/parallax_input.png' style='max-width:420px'>"
              "<figcaption>the input light field</figcaption></figure>")
    return ("<h2>The display as printed, walking past it</h2>\n<p>Every view along the centre "
            "view row and back, then down the centre column, beside the input's "
            "(<code>views/parallax.png</code>, <code>views/parallax_input.png</code>: animated "
            "PNGs in step).</p>\n<div class='parallax'><figure><img src='views/parallax.png' "
            "style='max-width:420px'><figcaption>the display as printed</figcaption></figure>"
            f"{beside}</div>")


def solver_text(solver: object) -> str:
    """A solver description (``result.json`` → ``solver``: name and settings) in words, e.g.
    ``sart (relaxation 1, tiled)``; no Python dict in a report."""
    if not isinstance(solver, dict):
        return str(solver)
    name = str(solver.get("name", "solver"))
    parts = []
    for key, value in solver.items():
        if key == "name" or value is None or value is False:
            continue
        label = key.replace("_", " ")
        if value is True:
            parts.append(label)
        elif isinstance(value, float):
            parts.append(f"{label} {value:.4g}")
        elif isinstance(value, dict | list):
            continue  # per-iteration details live in result.json
        else:
            parts.append(f"{label} {value}")
    return f"{name} ({', '.join(parts)})" if parts else name


def poses_table(layers: list[dict], fixed: list[int] | None = None) -> str:
    """An HTML table of the layers' poses (``LayerPose.to_dict`` each, layer 1 first): offset,
    rotation and scale per layer in check-alignment's conventions, and, with ``fixed`` (layer
    numbers from 1), whether each layer was kept as printed or solved."""
    head = ("<tr><th>layer</th><th>x (mm, right)</th><th>y (mm, down)</th>"
            "<th>rotation (°, clockwise)</th><th>scale (%)</th>"
            + ("<th>in this solve</th>" if fixed is not None else "") + "</tr>")
    rows = []
    for n, p in enumerate(layers, start=1):
        role = ("" if fixed is None else
                f"<td>{'kept as printed' if n in fixed else 'solved'}</td>")
        rows.append(f"<tr><td>{n}</td><td>{p['dx_mm']:+.3f}</td><td>{p['dy_mm']:+.3f}</td>"
                    f"<td>{p['rotation_deg']:+.3f}</td><td>{p['scale_pct']:+.3f}</td>{role}</tr>")
    return f"<table class='poses'>{head}{''.join(rows)}</table>"


def closed_loop_html(closed: Mapping | None) -> str:
    """The report's section on the stack as built (``metrics.json``'s ``closed_loop``): the
    layers kept and their result, the poses, and the PSNR as designed, as assembled and
    re-solved when known; ``""`` for a solve of the design."""
    if not closed:
        return ""
    e = html.escape
    fixed = closed.get("fixed")
    parts = ["<h2>Closed loop: solved for the stack as built</h2>"]
    if fixed:
        names = ", ".join(map(str, fixed))
        parts.append(f"<p class='fixed'>Layer{'s' * (len(fixed) > 1)} {names} kept as printed "
                     f"from <code>{e(str(closed.get('from')))}</code>; the others solved "
                     "around them.</p>")
    poses = closed.get("poses")
    if poses:
        parts.append(f"<p>Poses from <code>{e(str(poses['file']))}</code> (x right and y down "
                     "as the viewer sees the stack, rotation about the mask centre):</p>")
        parts.append(poses_table(poses["layers"], fixed))
    if "psnr_design_db" in closed:
        source = e(str(closed.get("from", "the result kept")))
        rows = [("as designed", closed["psnr_design_db"],
                 f"<code>{source}</code> on the stack it was solved for"),
                ("as assembled", closed["psnr_assembled_db"],
                 f"<code>{source}</code> with its layers at the poses above"),
                ("re-solved", closed["psnr_resolved_db"], "this result at the poses above")]
        body = "".join(f"<tr><th>{k}</th><td>{v:.2f} dB</td><td>{why}</td></tr>"
                       for k, v, why in rows)
        parts.append(f"<table class='closed-loop'>{body}</table>")
        loss = closed["psnr_design_db"] - closed["psnr_assembled_db"]
        recovered = (f"; re-solving recovers {closed['recovery_pct']:.0f} % of it"
                     if "recovery_pct" in closed else "")
        effect = (f"costs {loss:.2f} dB{recovered}" if loss > 0 else
                  f"costs nothing ({-loss:.2f} dB better than designed)")
        parts.append(f"<p>PSNR as printed against the input. The assembly {effect}.</p>")
    return "\n".join(parts)


def write_assembled_report(out: Path, *, result: str, summary: Mapping) -> Path:
    """Write ``out/report.html`` and ``out/loss_views.png`` of ``simulate --poses``: the stack
    as assembled beside the design. ``summary`` is ``simulate.json``'s content (its poses,
    ``design_psnr_as_printed_db``, ``psnr_as_printed_db``, ``loss_db`` and every grid view's
    ``loss_db``; a ``--model`` run's ``psnr_model_db`` keys instead); returns the page's
    path."""
    from layered3d import rasterplot

    e = html.escape
    key = "psnr_model_db" if "psnr_model_db" in summary else "psnr_as_printed_db"
    views = {tuple(int(x) for x in name.split(",")): v for name, v in summary["views"].items()}
    rows = 1 + max(i for i, _ in views)
    cols = 1 + max(j for _, j in views)
    loss = np.full((rows, cols), np.nan)
    for (i, j), v in views.items():
        loss[i, j] = v["loss_db"]
    rasterplot.plot_view_psnr(out / "loss_views.png", loss.tolist(),
                              "PSNR lost per view as assembled (dB)")
    head = "<tr><th>i \\ j</th>" + "".join(f"<th>{j}</th>" for j in range(cols)) + "</tr>"
    body = "".join(
        f"<tr><th>{i}</th>" + "".join(
            f"<td>{loss[i, j]:.2f}</td>" if np.isfinite(loss[i, j]) else "<td></td>"
            for j in range(cols)) + "</tr>" for i in range(rows))
    worst = max(views, key=lambda ij: views[ij]["loss_db"])
    poses = summary["poses"]
    what = e(str(summary["rendered"]))
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>layered3d: {e(result)} as assembled</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; max-width: 1200px; }}
td, th {{ padding: 2px 8px; text-align: right; }}
table.psnr th {{ text-align: left; }}
img {{ max-width: 420px; }}
</style></head><body>
<h1>{e(result)} as assembled</h1>
<p>The views of the stack with every layer at the poses of <code>{e(str(poses['file']))}</code>
beside the design's, {what}.</p>
{poses_table(poses['layers'])}
<h2>PSNR against the input</h2>
<table class="psnr"><tr><th>as designed</th><td>{summary['design_' + key]:.2f} dB</td></tr>
<tr><th>as assembled</th><td>{summary[key]:.2f} dB</td></tr>
<tr><th>lost</th><td>{summary['loss_db']:.2f} dB</td></tr></table>
<h2>Loss per view (dB; view row i, view column j)</h2>
<p class="worst">Most lost: view {worst[0]},{worst[1]}, {views[worst]['loss_db']:.2f} dB
({views[worst]['design_' + key]:.2f} → {views[worst][key]:.2f} dB).</p>
<table class="loss">{head}{body}</table>
<p><img src="loss_views.png" alt="PSNR lost per view as assembled"></p>
<p>Files: <code>simulate.json</code> (every view's PSNR as designed and as assembled),
<code>sim_rII_cJJ.png</code>, <code>error_rII_cJJ.png</code>.</p>
</body></html>
"""
    path = out / "report.html"
    write_text(path, page)
    return path


#: Placeholder in ``report.html`` where :func:`link_pdf` puts the printing section.
PRINT_MARK = "<!-- layered3d: print section -->"


def link_pdf(out: Path, pdf: str, description: str) -> None:
    """Add a section linking the masks' PDF ``pdf`` (relative to ``out``) to ``out/report.html``
    (the demo writes the PDF after the report); again replaces the earlier link."""
    path = out / "report.html"
    page = path.read_text(encoding="utf-8")
    start = page.find(PRINT_MARK)
    if start < 0:
        raise ValueError(f"{path}: no print section placeholder (not a layered3d report)")
    end = page.find(PRINT_MARK, start + len(PRINT_MARK))
    e = html.escape
    section = (f"{PRINT_MARK}<h2>Print</h2>\n<p><a href='{e(pdf)}'>{e(pdf)}</a>: "
               f"{e(description)}</p>{PRINT_MARK}")
    page = page[:start] + section + (page[end + len(PRINT_MARK):] if end >= 0
                                     else page[start + len(PRINT_MARK):])
    write_text(path, page)


def write_report(out: Path, *, meta: dict, metrics: dict, history: list[HistoryEntry],
                 views: list[tuple[int, int]], transmittance: np.ndarray,
                 printed_frames: Mapping[tuple[int, int], np.ndarray],
                 input_frames: Mapping[tuple[int, int], np.ndarray],
                 pool: Executor | None = None) -> Path:
    """Write ``out/report.html`` (and its plots, layer previews and parallax animations) for
    a finished optimisation with layers ``transmittance`` ``(N, H, W, C)``; returns its path.

    ``printed_frames`` and ``input_frames`` are the animations' frames (views as printed, the
    input; :func:`layered3d.pipeline.write_views` returns them). The previews and animations
    are encoded on ``pool``'s threads (default: a pool of its own) while the plots draw.
    """
    grid = (int(meta["views"][0]), int(meta["views"][1]))
    own_pool = pool is None
    workers = pool or ThreadPoolExecutor(max_workers=images.WRITE_THREADS)
    try:
        files = [workers.submit(images.write_srgb_png, out / f"preview_layer_{n:02d}.png",
                                transmittance[n]) for n in range(transmittance.shape[0])]
        animations = [workers.submit(images.write_parallax, out / "views" / name, frames, grid)
                      for name, frames in (("parallax.png", printed_frames),
                                           ("parallax_input.png", input_frames))]
        _plot_history(out / "psnr_time.png", history, metrics["psnr_as_printed_db"])
        _plot_view_psnr(out / "psnr_views.png", metrics["per_view_psnr_as_printed_db"])
        images.write_colour_bar(out / "error_scale.png")
        for f in files:
            f.result()
        parallax, parallax_input = (f.result() for f in animations)
    finally:
        if own_pool:
            workers.shutdown(wait=True, cancel_futures=True)
    d = meta["display"]
    display = Display.from_dict(d)
    e = html.escape
    rows = [
        ("scene", meta["scene"]), ("input", meta["input"]),
        ("views × resolution", f"{meta['views'][0]}×{meta['views'][1]} × {meta['resolution'][0]}×"
                               f"{meta['resolution'][1]}, {meta['channels']} channel(s)"),
        ("geometry", geometry_text(meta["geometry"])),
        ("display", f"{d['layers']} layers, {d['resolution_px'][0]}×{d['resolution_px'][1]} px, "
                    f"{d['layer_size_mm'][0]:.1f}×{d['layer_size_mm'][1]:.1f} mm, "
                    f"{d['thickness_mm']} mm thick, t_min {d['min_transmission']}"),
        ("stack", display.stack.description() if display.stack is not None else "air (no stack)"),
        ("image plane", display.image_plane_description()),
        ("solver", f"{solver_text(metrics['solver'])}, {metrics['iterations']} iterations "
                   f"(stopped by {metrics['stopped_by']}), {metrics['interpolation']}, {metrics['projector']}"),
        ("PSNR as printed", f"{metrics['psnr_as_printed_db']:.2f} dB (RMSE "
                            f"{metrics['rmse_as_printed']:.4f}): what the printed, assembled "
                            f"display shows ({metrics['as_printed']['description']})"),
        ("PSNR as printed, sRGB", f"{metrics['psnr_as_printed_srgb_db']:.2f} dB: the same "
                                  "views compared in sRGB values (perceptual; linear light "
                                  "flatters dark scenes)"),
        ("PSNR, solver model", f"{metrics['psnr_model_db']:.2f} dB (RMSE {metrics['rmse_model']:.4f}): "
                               f"what the solver optimised ({metrics['solver_model']})"),
        ("time", f"solve {metrics['seconds']:.2f} s, set-up {metrics['setup_seconds']:.2f} s"),
        ("left out", f"{metrics['unreached_pixels']:,}"
                     + (f" of {metrics['layer_pixels']:,}" if "layer_pixels" in metrics else "")
                     + " layer pixels no ray reaches (printed clear), "
                     f"{metrics['missed_rays']} rays that cross no layer"),
    ]
    table = "\n".join(f"<tr><th>{e(k)}</th><td>{e(str(v))}</td></tr>" for k, v in rows)
    per_view = metrics["per_view_psnr_as_printed_db"]
    cells = []
    for i, j in views:
        name = images.view_name(i, j)
        cells.append(
            f"<tr><td>view ({i}, {j})<br>{per_view[i][j]:.2f} dB</td>"
            f"<td><img src='views/input_{name}.png'></td><td><img src='views/sim_{name}.png'></td>"
            f"<td><img src='views/error_{name}.png'></td></tr>")
    layer_cells = "".join(
        f"<figure><img src='preview_layer_{n:02d}.png'><figcaption>layer {n} "
        f"(z = {z:+.2f} mm)</figcaption></figure>" for n, z in enumerate(d["layer_z_mm"]))
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>layered3d report: {e(meta['scene'])}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; max-width: 1200px; }}
table.info th {{ text-align: left; padding-right: 1em; vertical-align: top; }}
img {{ image-rendering: pixelated; max-width: 280px; width: 100%; }}
div.parallax {{ display: flex; gap: 1em; }}
div.parallax figure {{ width: 420px; }}
table.views td {{ padding: 4px; vertical-align: middle; }}
table.poses td, table.poses th, table.closed-loop td {{ padding: 2px 8px; text-align: right; }}
table.closed-loop th, table.closed-loop td:last-child {{ text-align: left; }}
figure {{ display: inline-block; margin: 0 8px 8px 0; width: 220px; }}
</style></head><body>
<h1>layered3d: {e(meta['scene'])}</h1>
<table class="info">{table}</table>
{closed_loop_html(metrics.get("closed_loop"))}
<h2>Error against run time</h2>
<img src="psnr_time.png" style="max-width:640px"> <img src="psnr_views.png" style="max-width:420px">
{_parallax_html(parallax, parallax_input)}
<h2>Views: input, the display as printed, error (per-pixel RMSE over channels, 0–{images.ERROR_MAP_MAX})</h2>
<p><img src="error_scale.png" alt="error colour scale: 0 to {images.ERROR_MAP_MAX}"></p>
<table class="views"><tr><th></th><th>input</th><th>as printed</th><th>error</th></tr>
{''.join(cells)}</table>
<h2>Layers (transmittance, back to front)</h2>
{layer_cells}
<p>Files: <code>layers.npz</code> (key <code>transmittance</code>), <code>layer_NN.png</code>
(16-bit linear transmittance), <code>views/</code>, <code>history.csv</code>,
<code>metrics.json</code>, <code>result.json</code>.</p>
{PRINT_MARK}{PRINT_MARK}
</body></html>
"""
    path = out / "report.html"
    write_text(path, page)
    return path
