"""Report PNGs of a measurement: what an analyst looks at after the shot.

- ``dt_<camera>.png``: one sector's d-t diagram with the ROI and the extracted
  front events (the paper's Fig. 8), for every camera;
- ``radius_velocity.png``: radius and velocity against time per sector and camera
  (Fig. 10);
- ``velocity_distance.png``: velocity against distance beside Eq. 19-20;
- ``tables.png``: Table II (velocity) and Table III (charge) of this shot;
- ``motion_field.png``: the 3D front at several times and its projection into
  each view (Fig. 12-13).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fieldrig import physics
from fieldrig.measure.analysis import Measurement
from fieldrig.measure.extract import SectorFront
from fieldrig.measure.summary import summary_table

CAMERA_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int = 110) -> Path:
    """Write a figure as PNG and free it (reports run inside the daemon too)."""
    fig.savefig(path, dpi=dpi)
    _plt().close(fig)
    return path


def _colours(measurement: Measurement) -> dict[str, str]:
    return {name: CAMERA_COLOURS[i % len(CAMERA_COLOURS)]
            for i, name in enumerate(measurement.result.cameras)}


def _ms(t_us: np.ndarray, origin_us: float) -> np.ndarray:
    return (np.asarray(t_us, float) - origin_us) / 1000.0


def write_report(measurement: Measurement, directory: str | Path,
                 truth_velocity: dict[float, float] | None = None,
                 truth_charge_kg: float | None = None) -> list[Path]:
    """Write every plot into ``directory``; returns the paths written."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = [_dt_diagram(measurement, name, out) for name in measurement.fronts]
    paths.append(_radius_velocity(measurement, out))
    paths.append(_velocity_distance(measurement, out))
    paths.append(_tables(measurement, out, truth_velocity, truth_charge_kg))
    if measurement.result.motion_field is not None:
        paths.append(_motion_field(measurement, out))
    return [p for p in paths if p is not None]


def _showcase_sector(sectors: list[SectorFront]) -> SectorFront | None:
    """The measured sector closest to image-up (270 deg), where the front runs longest."""
    ok = [s for s in sectors if s.ok and s.roi is not None]
    if not ok:
        return None
    return min(ok, key=lambda s: abs((s.alpha_deg - 270.0 + 180.0) % 360.0 - 180.0))


def _dt_diagram(measurement: Measurement, name: str, out: Path) -> Path | None:
    plt = _plt()
    fronts = measurement.fronts[name]
    sector = _showcase_sector(fronts.sectors)
    if sector is None:
        return None
    origin = measurement.result.detonation_us or 0.0
    roi = sector.roi
    t = _ms(sector.t_us, origin)
    d = sector.d_px
    fig, (left, right) = plt.subplots(1, 2, figsize=(14, 5.5), constrained_layout=True)
    t_edges = np.arange(t.min(), t.max() + 0.1, 0.1)
    d_edges = np.arange(0, d.max() + 2, 2.0)
    hist, _, _ = np.histogram2d(t, d, bins=(t_edges, d_edges))
    left.pcolormesh(t_edges, d_edges, np.log1p(hist.T), cmap="Greys", shading="flat")
    band_t = np.array([roi.t1_us, roi.t2_us])
    for ax in (left, right):
        upper = roi.line(band_t) + roi.epsilon_px
        ax.plot(_ms(band_t, origin), upper, "b-", lw=1.2, label="ROI (Eq. 6)")
        ax.plot(_ms(band_t, origin), upper - roi.band_px, "b-", lw=1.2)
        ax.plot(_ms([roi.t1_us, roi.t1_us], origin), [upper[0] - roi.band_px, upper[0]], "b-", lw=1.2)
        ax.plot(_ms([roi.t2_us, roi.t2_us], origin), [upper[1] - roi.band_px, upper[1]], "b-", lw=1.2)
        ax.set_xlabel("time since detonation (ms)")
        ax.set_ylabel("distance d from the blast centre's image point (px)")
    left.plot(_ms([roi.t1_us, roi.t2_us], origin), [roi.d1_px, roi.d2_px], "o", color="tab:orange",
              label="reference points (annular windows)")
    left.set_title(f"{name}, alpha = {sector.alpha_deg:.0f} deg: all events of the sector "
                   f"(log density)")
    left.legend(loc="upper left")
    inside = roi.contains(d, sector.t_us)
    right.plot(t[inside], d[inside], ".", ms=2, color="tab:red", label="ROI candidates")
    right.plot(t[sector.front], d[sector.front], ".", ms=2, color="gold",
               label=f"front events S' ({sector.front.size})")
    if sector.seeds:
        (ta, da), (tb, db) = sector.seeds
        right.plot(_ms([ta, tb], origin), [da, db], "k-", lw=1, label="seed slope k_tau")
        right.plot(_ms([ta, tb], origin), [da, db], "ks", ms=5)
    right.set_title(f"slope-iterative extraction (q' = {roi.band_px:.0f} px, "
                    f"epsilon = {roi.epsilon_px:.1f} px)")
    right.legend(loc="upper left")
    return _save(fig, out / f"dt_{name}.png")


def _radius_velocity(measurement: Measurement, out: Path) -> Path:
    plt = _plt()
    colours = _colours(measurement)
    origin = measurement.result.detonation_us or 0.0
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 9), sharex=True, constrained_layout=True)
    for name, camera in measurement.result.cameras.items():
        first = True
        for angle in camera.angles:
            if angle.status != "ok":
                continue
            t = _ms(angle.t_us, origin)
            label = name if first else None
            top.plot(t, angle.r_m, color=colours[name], lw=0.8, alpha=0.7, label=label)
            bottom.plot(t, angle.v_mps, color=colours[name], lw=0.8, alpha=0.7, label=label)
            first = False
    nominal = measurement.station.blast.charge_kg
    if nominal:
        grid = np.linspace(2.0, 30.0, 200)
        r = physics.radius_at(grid * 1e-3, nominal)
        top.plot(grid, r, "k--", lw=1, label=f"Eq. 19-20, {1000 * nominal:.0f} g")
        bottom.plot(grid, physics.empirical_velocity(np.maximum(r, 2.0), nominal), "k--", lw=1)
    top.set_ylabel("front radius (m)")
    top.set_title("Radius per sector and view (Psi fits, Eq. 12-14)")
    top.legend()
    bottom.set_ylabel("front velocity dPsi/dt (m/s)")
    bottom.set_xlabel("time since detonation (ms)")
    bottom.set_ylim(320, 520)
    bottom.set_title("Velocity per sector and view")
    return _save(fig, out / "radius_velocity.png")


def _velocity_distance(measurement: Measurement, out: Path) -> Path:
    plt = _plt()
    colours = _colours(measurement)
    result = measurement.result
    fig, ax = plt.subplots(figsize=(10, 6.5), constrained_layout=True)
    for name, camera in result.cameras.items():
        first = True
        for angle in camera.angles:
            if angle.status != "ok":
                continue
            ax.plot(angle.r_m, angle.v_mps, color=colours[name], lw=0.6, alpha=0.4,
                    label=f"{name}: v(r) per sector" if first else None)
            first = False
            for sv in angle.velocity_at:
                ax.plot(sv.distance_m, sv.velocity_mps, ".", color=colours[name], ms=4)
    r = np.linspace(2.5, 12.0, 200)
    if result.nominal_charge_kg:
        ax.plot(r, physics.empirical_velocity(r, result.nominal_charge_kg), "k--", lw=1.5,
                label=f"Eq. 19-20, nominal {1000 * result.nominal_charge_kg:.0f} g")
    if result.charge_combined.charge_kg:
        ax.plot(r, physics.empirical_velocity(r, result.charge_combined.charge_kg), "k:", lw=1.5,
                label=f"Eq. 19-20, measured {1000 * result.charge_combined.charge_kg:.0f} g")
    rows = [row for row in result.velocity_at if row.velocity_mps is not None]
    if rows:
        x = [row.distance_m for row in rows]
        y = [row.velocity_mps for row in rows]
        low = [row.velocity_mps - (row.low_mps or row.velocity_mps) for row in rows]
        high = [(row.high_mps or row.velocity_mps) - row.velocity_mps for row in rows]
        ax.errorbar(x, y, yerr=[low, high], fmt="D", color="black", ms=7, capsize=5,
                    label="median over sectors and views (bars: Eq. 21 bounds)")
    ax.set_xlabel("distance from the blast centre (m)")
    ax.set_ylabel("front velocity (m/s)")
    ax.set_ylim(330, 480)
    ax.set_title("Velocity against distance")
    ax.legend()
    return _save(fig, out / "velocity_distance.png")


def _tables(measurement: Measurement, out: Path, truth_velocity: dict[float, float] | None,
            truth_charge_kg: float | None) -> Path:
    plt = _plt()
    text = summary_table(measurement.result, truth_velocity, truth_charge_kg)
    text += ("\n\nthe paper (600 g, sensors at 4 / 6 / 8 m):\n"
             f"  {'Table II, ours average (m/s)':<30}{'402.03':>10}{'373.38':>10}{'360.87':>10}\n"
             f"  {'Table II, std dev (m/s)':<30}{'12.38':>10}{'13.22':>10}{'9.10':>10}\n"
             f"  {'Table III, charge (g)':<30}{'657.46':>10}{'707.12':>10}{'620.48':>10}")
    lines = text.splitlines()
    fig = plt.figure(figsize=(9.5, 0.19 * len(lines) + 0.7))
    fig.text(0.02, 1 - 0.3 / fig.get_figheight(),
             "Table II (velocity) and Table III (charge equivalent) of this shot",
             va="top", fontsize=12, weight="bold")
    fig.text(0.02, 1 - 0.65 / fig.get_figheight(), text, va="top", family="monospace",
             fontsize=9.5, linespacing=1.25)
    return _save(fig, out / "tables.png")


def _motion_field(measurement: Measurement, out: Path) -> Path:
    plt = _plt()
    colours = _colours(measurement)
    field = measurement.result.motion_field
    names = list(measurement.result.cameras)
    fig = plt.figure(figsize=(6 + 5 * len(names), 6), constrained_layout=True)
    ax3 = fig.add_subplot(1, len(names) + 1, 1, projection="3d")
    q = measurement.station.blast.center
    for moment in field.times:
        d = np.asarray(moment.directions)
        r = np.asarray(moment.radii_m)[:, None]
        p = q + d * r
        for name in names:
            mine = np.asarray([c == name for c in moment.cameras])
            if mine.any():
                ax3.scatter(p[mine, 0], p[mine, 1], p[mine, 2], s=6, color=colours[name])
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("limb points in 3D, all times\n(colour: view)")
    origin = measurement.result.detonation_us or 0.0
    for k, name in enumerate(names, start=2):
        ax = fig.add_subplot(1, len(names) + 1, k)
        cam = measurement.station.cameras[name]
        for moment in field.times:
            pts = np.asarray(moment.projections.get(name, []))
            if pts.size:
                ax.plot(pts[:, 0], pts[:, 1], ".", color="0.55", ms=2.5)
        moment = field.times[len(field.times) // 2]
        d = np.asarray(moment.directions)
        p = q + d * np.asarray(moment.radii_m)[:, None]
        for other in names:
            mine = np.asarray([c == other for c in moment.cameras])
            if mine.any():
                u, v, _ = cam.project(p[mine])
                ax.plot(u, v, "o", ms=3, color=colours[other], label=f"from {other}")
        b = measurement.result.cameras[name].blast_image_px
        ax.plot(*b, "k+", ms=10)
        ax.set_xlim(0, cam.width)
        ax.set_ylim(cam.height, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name}: fitted surface's limb (grey, {len(field.times)} times); "
                     f"points at {(moment.t_us - origin) / 1000:.1f} ms", fontsize=9)
        ax.legend(fontsize=8, loc="lower right")
    return _save(fig, out / "motion_field.png", dpi=100)


def coverage_plot(data: dict, path: str | Path) -> Path:
    """Each coverage shot's intervals (relative to the truth) per quantity."""
    plt = _plt()
    quantities = [q for q in data["summary"] if q != "pooled"]
    fig, axes = plt.subplots(1, len(quantities), figsize=(2.6 * len(quantities), 4.2), sharey=False)
    for ax, quantity in zip(np.atleast_1d(axes), quantities, strict=True):
        rows = [r for shot in data["shots"] for r in shot["rows"]
                if r["quantity"] == quantity and r["inside"] is not None]
        for k, r in enumerate(rows):
            scale = 100.0 / r["truth"]
            colour = "tab:blue" if r["inside"] else "tab:red"
            ax.plot([k, k], [(r["low"] - r["truth"]) * scale, (r["high"] - r["truth"]) * scale],
                    color=colour, lw=2)
            ax.plot(k, (r["estimate"] - r["truth"]) * scale, "k.", ms=4)
        ax.axhline(0, color="k", lw=0.8)
        row = data["summary"][quantity]
        ax.set_title(f"{quantity}\n{100 * row['coverage']:.0f} % of {row['cases']}", fontsize=9)
        ax.set_xlabel("shot")
    np.atleast_1d(axes)[0].set_ylabel("95 % interval - truth (% of truth)")
    fig.suptitle("Statistical 95 % intervals on simulated shots (red: misses the truth)", fontsize=10)
    fig.tight_layout()
    return _save(fig, Path(path))
