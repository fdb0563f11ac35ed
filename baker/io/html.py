"""report.html for a run: per job its status, a 3D viewer (baker.io.viewer), maps (thumbnails),
re-render views, metrics against budgets, timings and warnings. Viewable offline as a file: images
and the viewers' data are files beside it, paths are relative, the viewer's script is inlined once."""

import html
import json
from pathlib import Path

import numpy as np

from baker.errors import BakerError
from baker.io.files import write_bytes_atomic
from baker.io.images import read_image, write_image
from baker.io.viewer import viewer_script, write_viewer_data

THUMBNAIL = 256  # pixels on the longest side
MAX_THUMBNAILS = 24  # per job (a specular chain has dozens of files)
IMAGE_SUFFIXES = (".png", ".exr", ".hdr")

STYLE = """
body { font: 14px system-ui, sans-serif; margin: 24px; color: #222; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 32px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 8px 0; } td, th { padding: 3px 10px; border: 1px solid #ddd; text-align: left; }
.ok { color: #176617; font-weight: bold; } .failed { color: #b00020; font-weight: bold; }
.pass { background: #e6f4e6; } .fail { background: #fbe3e6; }
figure { display: inline-block; margin: 4px 8px 8px 0; } figcaption { font-size: 12px; color: #555; }
img { image-rendering: pixelated; border: 1px solid #ccc; background: #888; }
.warning { color: #8a5a00; }
.baker-viewer canvas { display: block; border: 1px solid #ccc; } .baker-viewer-panel { margin: 4px 0; }
.baker-viewer-panel label { margin-right: 10px; white-space: nowrap; }
"""


def write_html_report(output_dir: Path, entries, *, name="report.html"):
    """Write ``output_dir/<name>`` (report.html).

    entries : [{"job": name, "report": report.json dict (may be a failure report), "verify": verify
    result or None}], in run order. Thumbnails of the maps go to ``<job>/thumbs/``.
    """
    output_dir = Path(output_dir)
    failed = [e["job"] for e in entries if _status(e) != "ok"]
    viewers = _write_viewers(output_dir, entries)
    environment = next((v["data"] for v in viewers.values() if v["environment"]), None)  # the first envmap job's
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>baker report</title><style>{STYLE}</style></head><body>",
             "<h1>baker report</h1>",
             f"<p>{len(entries) - len(failed)} of {len(entries)} jobs passed"
             + (f"; failed: {_e(', '.join(failed))}" if failed else "") + "</p>"]
    for entry in entries:
        parts.append(_job_section(output_dir, entry, viewers.get(entry["job"]), environment))
    if any(v["models"] for v in viewers.values()):  # the viewer's script, once per report
        init = json.dumps({"environment": environment}).replace("</", "<\\/")
        parts.append(f"<script>{viewer_script()}</script><script>bakerViewer.init({init});</script>")
    parts.append("</body></html>")
    write_bytes_atomic(output_dir / name, "\n".join(parts).encode())


def _write_viewers(output_dir, entries):
    """{job: viewer description} for the successful jobs with a GLB or an environment (their
    <job>/viewer.js written); a job whose data cannot be made gets none, with a warning on the page."""
    viewers = {}
    for entry in entries:
        if entry["report"].get("status") != "ok":
            continue
        try:
            viewer = write_viewer_data(output_dir / entry["job"], entry["job"], entry["report"])
        except (BakerError, OSError) as exc:
            entry.setdefault("viewer_error", str(exc))
            continue
        if viewer is not None:
            viewers[entry["job"]] = viewer
    return viewers


def _status(entry):
    if entry["report"].get("status") != "ok":
        return "failed"
    verify = entry.get("verify")
    return "ok" if verify is None or verify["passed"] else "failed"


def _job_section(output_dir, entry, viewer, environment):
    name, report, verify = entry["job"], entry["report"], entry.get("verify")
    job_dir = output_dir / name
    status = _status(entry)
    out = [f"<h2 id='{_e(name)}'>{_e(name)} <span class='{status}'>{status}</span></h2>"]
    if report.get("status") != "ok":
        out.append(f"<p class='failed'>bake failed in stage {_e(report.get('stage'))}: {_e(report.get('error'))}</p>")
    for error in (verify or {}).get("errors", []):
        out.append(f"<p class='failed'>verify: {_e(error)}</p>")

    # the 3D viewer (opened on demand: one WebGL context per opened job)
    if viewer and viewer["models"]:
        lighting = f"lit by {_e(environment.split('/')[0])}'s environment" if environment else "neutral lighting"
        out += [f"<h3>3D viewer: {_e(', '.join(viewer['models']))} ({lighting})</h3>",
                f"<div class='baker-viewer' data-job='{_e(name)}' data-src='{_e(viewer['data'])}'>"
                f"<button type='button' onclick='bakerViewer.open(this.parentNode.dataset.job)'>open the 3D viewer</button></div>"]
    if entry.get("viewer_error"):
        out.append(f"<p class='warning'>3D viewer: {_e(entry['viewer_error'])}</p>")

    # maps
    figures = []
    for key, file in _image_outputs(report.get("outputs", {}))[:MAX_THUMBNAILS]:
        if not (job_dir / file).is_file():
            continue
        try:
            thumb = _thumbnail(job_dir, file)
        except BakerError as exc:  # a truncated or corrupt map: the report names it and goes on
            figures.append(f"<figure class='failed'>unreadable: {_e(file)}<figcaption>{_e(key)}: {_e(exc)}"
                           "</figcaption></figure>")
            continue
        figures.append(f"<figure><a href='{_e(name)}/{_e(file)}'><img src='{_e(name)}/{_e(thumb)}' width='{THUMBNAIL}'></a>"
                       f"<figcaption>{_e(key)}: {_e(file)}</figcaption></figure>")
    if figures:
        out += ["<h3>maps</h3>", "".join(figures)]

    # metrics against budgets
    if verify and verify.get("checks"):
        rows = ["<tr><th>map</th><th>metric</th><th>value</th><th>budget</th><th></th></tr>"]
        for check in verify["checks"]:
            css = "pass" if check["passed"] else "fail"
            rows.append(f"<tr class='{css}'><td>{_e(check['map'])}</td><td>{_e(check['metric'])}</td>"
                        f"<td>{check['value']:.4g}</td><td>&le; {check['budget']:.4g}</td><td>{'pass' if check['passed'] else 'FAIL'}</td></tr>")
        out += ["<h3>metrics against budgets</h3>", f"<table>{''.join(rows)}</table>"]

    # re-render views
    for map_name, views in (verify or {}).get("images", {}).items():
        out.append(f"<h3>{_e(map_name)} re-render: high-poly | baked low-poly | error</h3>")
        for view, images in views.items():
            cells = "".join(f"<figure><img src='{_e(name)}/{_e(images[k])}' width='192'><figcaption>{_e(view)} {k}</figcaption></figure>"
                            for k in ("high", "low", "error") if k in images)
            out.append(f"<div>{cells}</div>")

    # speed-vs-accuracy charts (baker chart)
    for chart in report.get("charts", []):
        out.append(f"<h3>time vs error: {_e(chart['key'])}</h3><img src='{_e(name)}/{_e(chart['png'])}' width='600'>")

    # what the job found in its inputs and made of them (counts: mesh sizes, which normals, charts...)
    counts = {key: value for key, value in report.get("counts", {}).items() if isinstance(value, (str, int, float))}
    if counts:
        rows = "".join(f"<tr><td>{_e(key)}</td><td>{_e(value)}</td></tr>" for key, value in counts.items())
        out += ["<h3>counts</h3>", f"<table>{rows}</table>"]

    # timings and warnings
    timings = report.get("timings_s", {})
    if timings:
        rows = "".join(f"<tr><td>{_e(stage)}</td><td>{seconds:.3f} s</td></tr>" for stage, seconds in timings.items())
        out += ["<h3>timings</h3>", f"<table>{rows}</table>"]
    for warning in report.get("warnings", []):
        out.append(f"<p class='warning'>warning: {_e(warning)}</p>")
    return "\n".join(out)


def _image_outputs(outputs, prefix=""):
    """[(label, relative path)] of the image files among a report's outputs (nested lists/dicts flattened)."""
    found = []
    for key, value in outputs.items():
        label = f"{prefix}{key}"
        if isinstance(value, dict):
            found += _image_outputs(value, f"{label}.")
        elif isinstance(value, list):
            found += _image_outputs({str(i): v for i, v in enumerate(value)}, f"{label}.")
        elif isinstance(value, str) and Path(value).suffix.lower() in IMAGE_SUFFIXES:
            found.append((label, value))
    return found


def _thumbnail(job_dir, file):
    """The map's preview: the one its job wrote from the pixels in memory (``write_thumbnail``),
    else made here by reading the map back."""
    name = thumbnail_name(file)
    path, source = job_dir / name, job_dir / file
    if not (path.is_file() and path.stat().st_mtime_ns >= source.stat().st_mtime_ns):
        write_thumbnail(job_dir, file, read_image(source))
    return name


def thumbnail_name(file):
    return f"thumbs/{str(Path(file).with_suffix('')).replace('/', '_')}.png"


def write_thumbnail(job_dir, file, pixels):
    """A small PNG preview of the map ``file`` (EXR/HDR tone-mapped by clamping to [0, 1]),
    from its pixels (H, W) or (H, W, C), or from ``thumbnail(pixels)`` made before (a thumbnail is
    its own): thumbs/<file>.png in the job folder, for report.html. Write it after the map: the
    report makes it again from the file when it is older (``_thumbnail``)."""
    write_image(job_dir / thumbnail_name(file), thumbnail(pixels), fmt="png8", colour="srgb")


def thumbnail(pixels):
    """The preview of a map's pixels (H, W) or (H, W, C): box-filtered to at most THUMBNAIL pixels
    a side, a two-channel map shown as RG, at most 4 channels, clipped to [0, 1]; (h, w, c) float32.
    ``thumbnail(thumbnail(p))`` equals ``thumbnail(p)`` exactly (its box is one texel)."""
    pixels = np.asarray(pixels, np.float32)
    pixels = pixels[..., None] if pixels.ndim == 2 else pixels
    height, width = pixels.shape[:2]
    step = max(1, int(np.ceil(max(height, width) / THUMBNAIL)))
    small = pixels[: height // step * step, : width // step * step]
    # box filter: rows summed first (contiguous blocks), in float64; 3.5x numpy's mean over both axes
    small = (small.reshape(height // step, step, width // step, step, -1).sum(axis=1, dtype=np.float64).sum(axis=2)
             / (step * step)).astype(np.float32)
    if small.shape[2] == 2:  # two-channel maps (e.g. a BRDF LUT): show as RG
        small = np.concatenate([small, np.zeros_like(small[..., :1])], axis=2)
    # a display image: the stored values shown as they are (tagged sRGB, no curve applied)
    return np.clip(small[..., :4], 0.0, 1.0)


def _e(text):
    return html.escape(str(text), quote=True)
