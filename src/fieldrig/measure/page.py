"""The shot report as one HTML page beside its PNGs (no internet: no script, font or
style from anywhere else; the images are files in the same directory).

Besides :func:`fieldrig.measure.report.write_report`'s plots it draws:

- ``frames_<camera>.png``: event frames (200 us of events each) at the times the
  front reaches 3-11 m, with the extracted front events on them (the paper's Fig. 9);
- ``field_surfaces.png``: the fitted 3D front at several times (Fig. 12);
- ``field_frames.png``: every view's event frame at one time with the measured limb
  points of all views projected into it (Fig. 13);
- ``gauges.png``: each gauge's record, its pick and Friedlander fit, and the
  optical arrival beside it (when gauge records are given).
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fieldrig.measure.analysis import Measurement
from fieldrig.measure.report import _colours, _plt, _save, write_report

FRAME_US = 200.0
"""Accumulation time of an event frame (the paper's Fig. 9 and 13)."""
FRAME_RADII_M = (3.0, 5.0, 7.0, 9.0, 11.0)


def event_frame(events: np.ndarray, width: int, height: int, t_us: float,
                span_us: float = FRAME_US) -> np.ndarray:
    """ON minus OFF events per pixel in [t - span/2, t + span/2) (events time-ordered)."""
    lo, hi = np.searchsorted(events["t"], [t_us - span_us / 2, t_us + span_us / 2])
    chunk = events[lo:hi]
    flat = chunk["y"].astype(np.int64) * width + chunk["x"].astype(np.int64)
    sign = np.where(chunk["p"] == 1, 1.0, -1.0)
    return np.bincount(flat, weights=sign, minlength=width * height)[: width * height].reshape(height, width)


def _front_pixels(measurement: Measurement, name: str, t_us: float, span_us: float = FRAME_US
                  ) -> tuple[np.ndarray, np.ndarray]:
    """x, y of the extracted front events of every sector within the frame's span."""
    fronts = measurement.fronts[name]
    width = fronts.polar.camera.width
    xs, ys = [], []
    for sector in fronts.sectors:
        if not sector.ok:
            continue
        t = sector.t_us[sector.front]
        keep = np.abs(t - t_us) < span_us / 2
        pixel = sector.pixel[sector.front][keep]
        xs.append(pixel % width)
        ys.append(pixel // width)
    if not xs:
        return np.empty(0), np.empty(0)
    return np.concatenate(xs), np.concatenate(ys)


def _time_at(measurement: Measurement, name: str, radius_m: float) -> float | None:
    """Median over the camera's sectors of when Psi reaches ``radius_m``."""
    times = [f.psi.time_at(radius_m) for f in measurement.fits.get(name, [])]
    times = [t for t in times if t is not None]
    return float(np.median(times)) if times else None


def _show_frame(ax, frame: np.ndarray) -> None:
    limit = max(float(np.percentile(np.abs(frame[frame != 0]), 99)) if np.any(frame) else 1.0, 1.0)
    ax.imshow(frame, cmap="gray", vmin=-limit, vmax=limit, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def _frames(measurement: Measurement, name: str, out: Path) -> Path | None:
    plt = _plt()
    camera = measurement.station.cameras[name]
    events = measurement.events[name]
    origin = measurement.result.detonation_us or 0.0
    times = [(r, _time_at(measurement, name, r)) for r in FRAME_RADII_M]
    times = [(r, t) for r, t in times if t is not None]
    if not times:
        return None
    fig, axes = plt.subplots(1, len(times), figsize=(4.2 * len(times), 3.0), constrained_layout=True)
    for ax, (radius, t) in zip(np.atleast_1d(axes), times, strict=True):
        _show_frame(ax, event_frame(events, camera.width, camera.height, t))
        x, y = _front_pixels(measurement, name, t)
        ax.plot(x, y, ".", ms=1.5, color="tab:orange")
        xb, yb = measurement.result.cameras[name].blast_image_px
        ax.plot(xb, yb, "+", color="tab:cyan", ms=10)
        ax.set_title(f"{(t - origin) / 1000:.2f} ms (front at ~{radius:g} m)", fontsize=9)
    fig.suptitle(f"{name}: event frames of {FRAME_US:.0f} us (grey: ON - OFF) and the "
                 f"extracted front events (orange)", fontsize=10)
    return _save(fig, out / f"frames_{name}.png")


def _field_surfaces(measurement: Measurement, out: Path) -> Path | None:
    from fieldrig.measure.field3d import surface_radius

    field = measurement.result.motion_field
    if field is None or not field.times:
        return None
    plt = _plt()
    moments = field.times[:: max(1, len(field.times) // 4)][:4]
    origin = measurement.result.detonation_us or 0.0
    theta, phi = np.meshgrid(np.linspace(0, np.pi, 25), np.linspace(0, 2 * np.pi, 49), indexing="ij")
    n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
    fig = plt.figure(figsize=(4.2 * len(moments), 4.4), constrained_layout=True)
    for k, moment in enumerate(moments, start=1):
        ax = fig.add_subplot(1, len(moments), k, projection="3d")
        r = surface_radius(np.asarray(moment.coefficients), n.reshape(-1, 3)).reshape(theta.shape)
        relative = (r - moment.mean_radius_m) / moment.mean_radius_m
        span = max(float(np.abs(relative).max()), 1e-4)
        colours = plt.get_cmap("coolwarm")((relative / span + 1) / 2)
        above = n[..., 2] * r > -measurement.station.blast.center[2]  # above ground
        x, y, z = (n[..., i] * r for i in range(3))
        z = np.where(above, z, np.nan)
        ax.plot_surface(x, y, z, facecolors=colours, linewidth=0, antialiased=False, shade=False)
        points = np.asarray(moment.directions) * np.asarray(moment.radii_m)[:, None]
        if points.size:
            ax.scatter(points[:, 0], points[:, 1], points[:, 2], s=2, c="k")
        ax.set_title(f"{(moment.t_us - origin) / 1000:.2f} ms: mean r {moment.mean_radius_m:.2f} m\n"
                     f"colour: r - mean, +-{100 * span:.2f} %", fontsize=9)
        limit = moment.mean_radius_m * 1.05
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_zlim(-measurement.station.blast.center[2], limit)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle("3D motion field: fitted front surface and measured limb points (Fig. 12)", fontsize=10)
    return _save(fig, out / "field_surfaces.png")


def _field_frames(measurement: Measurement, out: Path) -> Path | None:
    field = measurement.result.motion_field
    if field is None or not field.times:
        return None
    plt = _plt()
    moment = field.times[len(field.times) // 2]
    origin = measurement.result.detonation_us or 0.0
    colours = _colours(measurement)
    centre = measurement.station.blast.center
    world = centre + np.asarray(moment.directions) * np.asarray(moment.radii_m)[:, None]
    sources = np.asarray(moment.cameras)
    names = list(measurement.fronts)
    fig, axes = plt.subplots(1, len(names), figsize=(5.6 * len(names), 3.6), constrained_layout=True)
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        camera = measurement.station.cameras[name]
        _show_frame(ax, event_frame(measurement.events[name], camera.width, camera.height, moment.t_us))
        for source in names:
            mine = sources == source
            if not np.any(mine):
                continue
            u, v, z = camera.project(world[mine])
            seen = (z > 0) & camera.in_frame(u, v)
            ax.plot(u[seen], v[seen], "o", ms=3, color=colours[source], label=f"from {source}")
        ax.set_title(f"view {name} at {(moment.t_us - origin) / 1000:.2f} ms", fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle("Measured limb points of every view projected into each view (Eq. 18, Fig. 13)",
                 fontsize=10)
    return _save(fig, out / "field_frames.png")


def _gauges(measurement: Measurement, records: Sequence, out: Path) -> Path | None:
    from fieldrig.measure.gauges import friedlander, pick

    if not records:
        return None
    plt = _plt()
    rows = {g.name: g for g in measurement.result.gauges}
    fig, axes = plt.subplots(2, len(records), figsize=(4.8 * len(records), 6.4), constrained_layout=True,
                             squeeze=False)
    for k, record in enumerate(records):
        found = pick(record)
        row = rows.get(record.name)
        for ax, (before, after) in zip(axes[:, k], [(-0.2e-3, 2.5e-3), (-20e-6, 60e-6)], strict=True):
            window = (record.time_s >= found.arrival_s + before) & (record.time_s <= found.arrival_s + after)
            t = record.time_s[window]
            ax.plot((t - found.arrival_s) * 1e3, record.overpressure_kpa[window], lw=0.7, color="0.4",
                    label="record")
            tau = np.linspace(0, after, 400)
            ax.plot(tau * 1e3, found.baseline_kpa + friedlander(tau, found.peak_kpa, found.decay_s,
                                                                found.decay_b),
                    color="tab:red", lw=1.2, label=f"Friedlander fit: {found.peak_kpa:.2f} kPa")
            ax.axvline(0, color="tab:blue", lw=1, label="arrival (gauge)")
            if row is not None and row.optical_arrival_s is not None:
                ax.axvline((row.optical_arrival_s - found.arrival_s) * 1e3, color="tab:green", lw=1,
                           ls="--", label="arrival (optical)")
            ax.set_xlabel("time from the gauge's arrival (ms)")
            ax.set_ylabel("overpressure (kPa)")
        axes[0, k].set_title(f"{record.name}: {row.distance_m:.2f} m" if row else record.name, fontsize=9)
        axes[0, k].legend(fontsize=7)
        axes[1, k].set_title("the front (ringing, rise)", fontsize=9)
    fig.suptitle("Pressure gauges: records, picks (arrival, Friedlander peak) and the optical arrival",
                 fontsize=10)
    return _save(fig, out / "gauges.png")


def _cell(value: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if value is None else fmt.format(value)


def _table(head: list[str], rows: list[list[str]]) -> str:
    cells = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><thead><tr>{cells}</tr></thead><tbody>{body}</tbody></table>"


def _percent(value: float | None, reference: float | None) -> str:
    return "-" if value is None or not reference else f"{100 * (value / reference - 1):+.2f} %"


def _velocity_table(measurement: Measurement, truth_velocity: dict[float, float] | None) -> str:
    rows_at = measurement.result.velocity_at
    head = ["distance (m)"] + [f"{r.distance_m:g}" for r in rows_at]
    rows = [
        ["median (m/s)"] + [_cell(r.velocity_mps) for r in rows_at],
        ["95 % interval (m/s)"] + [f"{_cell(r.ci95_low_mps)} - {_cell(r.ci95_high_mps)}" for r in rows_at],
        ["  standard error: all / views (m/s)"] + [f"{_cell(r.stderr_mps, '{:.3f}')} / "
                                                   f"{_cell(r.stderr_views_mps, '{:.3f}')}" for r in rows_at],
        ["Eq. 21 bounds (m/s)"] + [f"{_cell(r.low_mps)} - {_cell(r.high_mps)}" for r in rows_at],
        ["mean (m/s)"] + [_cell(r.mean_mps) for r in rows_at],
        ["standard deviation over sectors (m/s)"] + [_cell(r.std_mps) for r in rows_at],
        ["sectors x views"] + [str(r.count) for r in rows_at],
    ]
    for camera in sorted({c for r in rows_at for c in r.per_camera}):
        rows.append([f"  median, {camera} (m/s)"] + [_cell(r.per_camera.get(camera)) for r in rows_at])
    rows.append(["empirical formula (m/s)"] + [_cell(r.empirical_mps) for r in rows_at])
    rows.append(["  error vs formula"] + [_percent(r.velocity_mps, r.empirical_mps) for r in rows_at])
    if truth_velocity:
        rows.append(["truth (m/s)"] + [_cell(truth_velocity.get(r.distance_m)) for r in rows_at])
        rows.append(["  error vs truth"] + [_percent(r.velocity_mps, truth_velocity.get(r.distance_m))
                                            for r in rows_at])
    return _table(head, rows)


def _charge_table(measurement: Measurement, truth_charge_kg: float | None) -> str:
    result = measurement.result
    charges = result.charge_equivalent

    def g(value: float | None, fmt: str = "{:.1f}") -> str:
        return "-" if value is None else fmt.format(1000 * value)

    reference = truth_charge_kg or result.nominal_charge_kg
    head = ["distance (m)"] + [f"{c.distance_m:g}" for c in charges] + ["combined"]
    combined = result.charge_combined
    rows = [
        ["charge equivalent (g)"] + [g(c.charge_kg) for c in charges] + [g(combined.charge_kg)],
        ["95 % interval (g)"] + [f"{g(c.ci95_low_kg)} - {g(c.ci95_high_kg)}" for c in charges]
        + [f"{g(combined.ci95_low_kg)} - {g(combined.ci95_high_kg)}"],
        ["Eq. 21 bounds (g)"] + [f"{g(c.low_kg, '{:.0f}')} - {g(c.high_kg, '{:.0f}')}" for c in charges]
        + [f"{g(combined.low_kg, '{:.0f}')} - {g(combined.high_kg, '{:.0f}')}"],
    ]
    if reference:
        label = "truth" if truth_charge_kg else "nominal"
        rows.append([f"error vs {label} {1000 * reference:.0f} g"]
                    + [_percent(c.charge_kg, reference) for c in charges]
                    + [_percent(combined.charge_kg, reference)])
    return _table(head, rows)


def _gauge_table(measurement: Measurement) -> str:
    gauges = sorted(measurement.result.gauges, key=lambda x: x.distance_m)
    head = ["gauge"] + [f"{x.name} ({x.distance_m:.2f} m)" for x in gauges]
    rows = [
        ["pressure sensor (m/s)"] + [f"{x.gauge_velocity_mps:.2f}" for x in gauges],
        ["empirical formula (m/s)"] + [_cell(x.empirical_velocity_mps) for x in gauges],
        ["ours* near the gauge (m/s)"] + [_cell(x.optical_velocity_mps) for x in gauges],
        ["  absolute error vs sensor / formula (m/s)"] + [
            "-" if x.optical_velocity_mps is None else
            f"{x.optical_velocity_mps - x.gauge_velocity_mps:+.2f} (P) / "
            f"{_cell(None if x.empirical_velocity_mps is None else x.optical_velocity_mps - x.empirical_velocity_mps, '{:+.2f}')} (E)"
            for x in gauges],
        ["  relative error vs sensor / formula"] + [
            f"{_percent(x.optical_velocity_mps, x.gauge_velocity_mps)} (P) / "
            f"{_percent(x.optical_velocity_mps, x.empirical_velocity_mps)} (E)" for x in gauges],
        ["  sectors used, median angle to the gauge"] + [
            f"{x.optical_sectors}, {_cell(x.optical_angle_deg, '{:.1f}')} deg" for x in gauges],
        ["peak overpressure: fit / largest sample (kPa)"] + [
            f"{x.peak_kpa:.3f} / {x.raw_peak_kpa:.3f}" for x in gauges],
        ["arrival after detonation: gauge / optical (ms)"] + [
            f"{1e3 * x.arrival_s:.4f} / {_cell(None if x.optical_arrival_s is None else 1e3 * x.optical_arrival_s, '{:.4f}')}"
            for x in gauges],
        ["charge from the gauge (g)"] + [f"{1000 * x.gauge_charge_kg:.1f}" for x in gauges],
    ]
    return _table(head, rows)


STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1500px; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
thead { background: #eee; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.3em 0; }
figure { margin: 0 0 1.2em; }
figcaption { font-size: 0.85em; color: #555; }
"""


def write_page(measurement: Measurement, directory: str | Path,
               gauge_records: Sequence | None = None,
               truth_velocity: dict[float, float] | None = None,
               truth_charge_kg: float | None = None, title: str | None = None) -> Path:
    """Every plot and ``report.html`` into ``directory``; returns the page's path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = write_report(measurement, out, truth_velocity, truth_charge_kg)
    frames = [_frames(measurement, name, out) for name in measurement.fronts]
    surfaces = _field_surfaces(measurement, out)
    projected = _field_frames(measurement, out)
    gauges = _gauges(measurement, gauge_records or [], out)
    result = measurement.result
    figure_captions = {p.name: c for p, c in [
        *[(f, "Event frames with the extracted front (Fig. 9)") for f in frames if f],
        *[(p, "d-t diagram of one sector: ROI and slope-iterative extraction (Fig. 8)")
          for p in paths if p.name.startswith("dt_")],
        *[(p, "Radius and velocity against time per sector and view (Fig. 10)")
          for p in paths if p.name == "radius_velocity.png"],
        *[(p, "Velocity against distance beside Eq. 19-20 (Fig. 11)")
          for p in paths if p.name == "velocity_distance.png"],
        *[(p, "3D motion field: limb points and the fitted surface's limb in each view")
          for p in paths if p.name == "motion_field.png"],
        *[(p, "3D motion field: the fitted surface at several times (Fig. 12)") for p in [surfaces] if p],
        *[(p, "Limb points of every view projected into each view (Fig. 13)") for p in [projected] if p],
        *[(p, "Pressure gauges: records and picks") for p in [gauges] if p],
    ]}
    order = [f.name for f in frames if f] + [p.name for p in [surfaces, projected] if p] \
        + ["motion_field.png", "radius_velocity.png", "velocity_distance.png"] \
        + [p.name for p in paths if p.name.startswith("dt_")] + ([gauges.name] if gauges else [])

    def figure(name: str) -> str:
        if not (out / name).exists():
            return ""
        caption = html.escape(figure_captions.get(name, name))
        return (f'<figure><img src="{html.escape(name)}" alt="{caption}">'
                f"<figcaption>{caption} ({html.escape(name)})</figcaption></figure>")

    detonation = (f"{result.detonation_us:.0f} us ({result.detonation_source})"
                  if result.detonation_us is not None else "unknown")
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title or f'fieldrig shot report: {result.station}')}</title>",
        f"<style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title or f'Shot report: {result.station}')}</h1>",
        f"<p>Cameras: {html.escape(', '.join(result.cameras))}. Detonation: {detonation}. "
        f"fieldrig {html.escape(str(result.parameters.get('fieldrig', '')))}.</p>",
        "<h2>Velocity (Table II)</h2>", _velocity_table(measurement, truth_velocity),
        "<p>The 95 % interval is statistical (sectors, fits, views, front offset; "
        "docs/measurement.md); Eq. 21's bounds are the paper's worst case for calibration "
        "and extraction errors.</p>",
        "<h2>Charge equivalent (Table III)</h2>", _charge_table(measurement, truth_charge_kg),
    ]
    if result.gauges:
        parts += ["<h2>Pressure gauges (Table II, first rows)</h2>", _gauge_table(measurement)]
    parts += ["<h2>Figures</h2>", *[figure(name) for name in order]]
    parts.append("</body></html>")
    page = out / "report.html"
    page.write_text("\n".join(parts) + "\n")
    return page
