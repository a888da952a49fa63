"""Plain-text tables of a result: Table II (velocity) and Table III (charge) style."""

from __future__ import annotations

from collections.abc import Mapping

from fieldrig.measure.result import AnalysisResult


def _f(value: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if value is None else fmt.format(value)


def _percent(value: float | None, reference: float | None) -> str:
    if value is None or not reference:
        return "-"
    return f"{100 * (value / reference - 1):+.2f} %"


def summary_table(result: AnalysisResult, truth_velocity: Mapping[float, float] | None = None,
                  truth_charge_kg: float | None = None) -> str:
    """Table II / III as text; with ``truth_*`` (a simulated shot) the errors against them."""
    head = ["distance (m)"] + [f"{row.distance_m:g}" for row in result.velocity_at]
    rows: list[list[str]] = [head]
    rows.append(["velocity median (m/s)"] + [_f(r.velocity_mps) for r in result.velocity_at])
    rows.append(["velocity mean (m/s)"] + [_f(r.mean_mps) for r in result.velocity_at])
    rows.append(["standard deviation (m/s)"] + [_f(r.std_mps) for r in result.velocity_at])
    rows.append(["sectors x views"] + [str(r.count) for r in result.velocity_at])
    rows.append(["95 % interval (m/s)"] + [f"{_f(r.ci95_low_mps)}-{_f(r.ci95_high_mps)}"
                                           for r in result.velocity_at])
    rows.append(["Eq. 21 bounds (m/s)"] + [f"{_f(r.low_mps)}-{_f(r.high_mps)}"
                                           for r in result.velocity_at])
    cameras = sorted({c for r in result.velocity_at for c in r.per_camera})
    for camera in cameras:
        rows.append([f"  median, {camera}"] + [_f(r.per_camera.get(camera))
                                               for r in result.velocity_at])
    if any(r.empirical_mps for r in result.velocity_at):
        rows.append(["empirical formula (m/s)"] + [_f(r.empirical_mps) for r in result.velocity_at])
        rows.append(["  error vs formula"] + [_percent(r.velocity_mps, r.empirical_mps)
                                              for r in result.velocity_at])
    if truth_velocity:
        rows.append(["truth (m/s)"] + [_f(truth_velocity.get(r.distance_m))
                                       for r in result.velocity_at])
        rows.append(["  error vs truth"] + [_percent(r.velocity_mps, truth_velocity.get(r.distance_m))
                                            for r in result.velocity_at])
    rows.append(["charge equivalent (g)"] + [_f(None if c.charge_kg is None else 1000 * c.charge_kg,
                                                "{:.1f}") for c in result.charge_equivalent])
    rows.append(["  95 % interval (g)"] + [
        f"{_f(None if c.ci95_low_kg is None else 1000 * c.ci95_low_kg, '{:.1f}')}-"
        f"{_f(None if c.ci95_high_kg is None else 1000 * c.ci95_high_kg, '{:.1f}')}"
        for c in result.charge_equivalent])
    rows.append(["  Eq. 21 bounds (g)"] + [
        f"{_f(None if c.low_kg is None else 1000 * c.low_kg, '{:.0f}')}-"
        f"{_f(None if c.high_kg is None else 1000 * c.high_kg, '{:.0f}')}"
        for c in result.charge_equivalent])
    reference = truth_charge_kg or result.nominal_charge_kg
    label = "truth" if truth_charge_kg else "nominal"
    if reference:
        rows.append([f"  error vs {label} {1000 * reference:.0f} g"] + [
            _percent(c.charge_kg, reference) for c in result.charge_equivalent])
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = ["  ".join(cell.ljust(widths[i]) if i == 0 else cell.rjust(widths[i])
                       for i, cell in enumerate(row)) for row in rows]
    combined = result.charge_combined
    line = f"combined charge equivalent: {_f(None if combined.charge_kg is None else 1000 * combined.charge_kg, '{:.1f}')} g"
    if combined.stderr_kg is not None and combined.charge_kg:
        half = 1000 * (combined.ci95_high_kg - combined.ci95_low_kg) / 2
        line += f" +- {half:.1f} g (95 %, +- {100 * half / (1000 * combined.charge_kg):.1f} %)"
    if reference and combined.charge_kg:
        line += f" ({_percent(combined.charge_kg, reference)} vs {label})"
    lines.append(line)
    det = f"detonation: {_f(result.detonation_us, '{:.0f}')} us ({result.detonation_source})"
    if result.detonation_fit_us is not None:
        det += f"; from R(t) and the combined charge: {result.detonation_fit_us:.0f} us"
    lines.append(det)
    return "\n".join(lines)


def gauge_table(result: AnalysisResult) -> str:
    """Table II's gauge rows: pressure sensor, this measurement near it ("Ours*"),
    the empirical formula, and the errors of this measurement against both; then the
    charge each gauge implies (Table III's row for the gauges)."""
    gauges = sorted(result.gauges, key=lambda g: g.distance_m)
    if not gauges:
        return ""
    head = ["gauge"] + [f"{g.name} ({g.distance_m:.2f} m)" for g in gauges]
    rows = [head]
    rows.append(["arrival (ms)"] + [f"{1e3 * g.arrival_s:.4f}" for g in gauges])
    rows.append(["  optical arrival (ms)"] + [_f(None if g.optical_arrival_s is None
                                                  else 1e3 * g.optical_arrival_s, "{:.4f}")
                                              for g in gauges])
    rows.append(["peak overpressure (kPa)"] + [f"{g.peak_kpa:.3f}" for g in gauges])
    rows.append(["  largest sample (kPa)"] + [f"{g.raw_peak_kpa:.3f}" for g in gauges])
    rows.append(["pressure sensor (m/s)"] + [f"{g.gauge_velocity_mps:.2f}" for g in gauges])
    rows.append(["empirical formula (m/s)"] + [_f(g.empirical_velocity_mps) for g in gauges])
    rows.append(["ours* near the gauge (m/s)"] + [_f(g.optical_velocity_mps) for g in gauges])
    rows.append(["  sectors, median angle"] + [
        f"{g.optical_sectors}, {_f(g.optical_angle_deg, '{:.1f}')} deg" for g in gauges])
    rows.append(["  error vs sensor (P)"] + [_percent(g.optical_velocity_mps, g.gauge_velocity_mps)
                                             for g in gauges])
    rows.append(["  error vs formula (E)"] + [_percent(g.optical_velocity_mps, g.empirical_velocity_mps)
                                              for g in gauges])
    rows.append(["charge from the gauge (g)"] + [f"{1000 * g.gauge_charge_kg:.1f}" for g in gauges])
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    return "\n".join("  ".join(cell.ljust(widths[i]) if i == 0 else cell.rjust(widths[i])
                               for i, cell in enumerate(row)) for row in rows)
